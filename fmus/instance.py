"""One instantiated FMU (fmpy underneath): instantiation, FMI calls with errors that name them, values.

Every failing FMI call raises :class:`~meshflight.errors.FMUError` naming
the FMU, the call, its status and the simulation time, and the FMU's own last
log message (which is kept, not printed: stdout stays the command's).
"""
from __future__ import annotations

import ctypes
import itertools
import weakref

import numpy as np

from meshflight.components.errors import FMUError

from . import archive, watchdog
from .me_integrate import MeIntegration
from .values import TypedAccess, ValueTypeError

_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


class FmuInstance(MeIntegration):
    """One instantiated and initialized FMU of an :class:`~.block.FmuBlock`.

    Parameters
    ----------
    block : FmuBlock
    instance_name : str, optional
    extra_starts : dict, optional
        Further start values by variable name (the linearizer's operating point).
    """

    def __init__(self, block, instance_name: str | None = None, extra_starts: dict | None = None,
                 interface: str | None = None):
        from ._fastinst import FMU2Model, FMU2Slave, FMU3Model, FMU3Slave   # fmpy's, function table cached
        self.block, info = block, block.info
        self.info, self.path, self.t = info, info.path, 0.0
        self.interface = interface or block.interface
        md = info.md
        kind = md.coSimulation if self.interface == "cs" else md.modelExchange
        cls = {(2, "cs"): FMU2Slave, (2, "me"): FMU2Model, (3, "cs"): FMU3Slave, (3, "me"): FMU3Model}
        cls = cls[(info.version, self.interface)]
        self.fmi = "fmi2" if info.version == 2 else "fmi3"
        kw = dict(guid=md.guid, unzipDirectory=archive.unpacked(self.path), modelIdentifier=kind.modelIdentifier,
                  instanceName=instance_name or block.name)
        self.fmu = None
        self.log: list[str] = []            # the FMU's log messages (the last few), for error messages
        self._log_refs = _logger(self, info.version)
        self.fmu = self._call("Instantiate", lambda: cls(**kw))
        self._call("Instantiate", lambda: self.fmu.instantiate(**self._log_refs[1]))
        self._instantiated = True
        in_vars = [(v, n) for p in block.input_ports.values() for v, n in p["vars"]]
        out_vars = [(v, n) for p in block.output_ports.values() for v, n in p["vars"]]
        self.vr_u = np.array([v.valueReference for v, _ in in_vars], np.uint32)
        self.vr_y = np.array([v.valueReference for v, _ in out_vars], np.uint32)
        self.n_u = sum(n for _, n in in_vars)
        self.n_y = sum(n for _, n in out_vars)
        # discrete inputs of a model-exchange FMU may only be set in event mode (FMI 2.0 §3.2.3, FMI 3.0 §3.2)
        split = self.interface == "me"
        disc = [split and v.variability == "discrete" for v, _ in in_vars]
        self._u_disc = np.array([d for d, (_, n) in zip(disc, in_vars) for _ in range(n)], bool)
        self._u_disc_last: np.ndarray | None = None
        self._in_cont = TypedAccess(self.fmu, info.version, [x for d, x in zip(disc, in_vars) if not d])
        self._in_disc = TypedAccess(self.fmu, info.version, [x for d, x in zip(disc, in_vars) if d])
        self._out = TypedAccess(self.fmu, info.version, out_vars)
        if info.version == 2:
            self._call("SetupExperiment", lambda: self.fmu.setupExperiment(startTime=0.0))
        starts = dict(block.start_values)
        starts.update(extra_starts or {})
        self._set_starts(starts)
        if info.version == 2:
            self._call("EnterInitializationMode", self.fmu.enterInitializationMode)
        else:
            self._call("EnterInitializationMode", lambda: self.fmu.enterInitializationMode(startTime=0.0))
        self._call("ExitInitializationMode", self.fmu.exitInitializationMode)
        self.nx = len(info.states)
        self.events: list[tuple[float, str]] = []   # (time, "state" | "time" | "step") of every event handled
        self._next_time_event: float | None = None
        self._initial_inputs_event = False
        self._self_sampled = bool(getattr(block, "self_sampled", False))
        if self.interface == "me":
            self.nz = int(md.numberOfEventIndicators or 0)
            self._z = np.zeros(self.nz)
            self._pz = self._z.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
            self._event_iteration()
            self._call("EnterContinuousTimeMode", self.fmu.enterContinuousTimeMode)
            self._initial_inputs_event = bool(self.n_u) and getattr(block, "self_sampled", False)
            self._x = np.zeros(self.nx)
            self._dx = np.zeros(self.nx)
            self._px = self._x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
            self._pdx = self._dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
            self._get_x = getattr(self.fmu, "getContinuousStates")
            self._get_dx = getattr(self.fmu, "getDerivatives" if info.version == 2 else "getContinuousStateDerivatives")
        if info.version == 2:
            self._get, self._set = self.fmu.getReal, self.fmu.setReal
        else:
            self._get, self._set = self.fmu.getFloat64, self.fmu.setFloat64

    # -- error handling -----------------------------------------------------------------
    # calls that may run long (or forever) go through the watchdog's worker thread, so Ctrl-C works
    _GUARDED = frozenset({"Instantiate", "EnterInitializationMode", "ExitInitializationMode", "DoStep",
                          "NewDiscreteStates", "UpdateDiscreteStates"})

    def _call(self, what: str, fn):
        try:
            if what in self._GUARDED:
                return self._guarded(what, fn)
            return fn()
        except FMUError:
            raise
        except Exception as e:  # noqa: BLE001 - fmpy raises FMICallException or plain Exception
            status = getattr(e, "status", None)
            st = _STATUS[status] if isinstance(status, int) and 0 <= status < len(_STATUS) else "failed"
            func = getattr(e, "function", None) or f"{self.fmi}{what}"
            raise FMUError(f"block {self.block.name!r}: {func} returned {st} at t = {self.t:g} s"
                           + ("" if status is not None else f" ({e})") + self.last_log(), file=self.path,
                           block=self.block.name) from None

    def last_log(self) -> str:
        """``"; the FMU logged: …"`` with its last error or warning message (empty if none)."""
        return f"; the FMU logged: {self.log[-1]}" if getattr(self, "log", None) else ""

    def _guarded(self, what: str, fn):
        timeout = self.block.params.get("fmu_timeout") or None
        if timeout is None and self.info.bounded:
            return fn()     # meshflight's own FMUs cannot hang: no thread hand-off
        try:
            return watchdog.call(fn, timeout)
        except watchdog.Abandoned:
            self.stuck = True
            raise FMUError(f"block {self.block.name!r}: {self.fmi}{what} did not return within {timeout:g} s "
                           f"(fmu_timeout) at t = {self.t:g} s; the call was abandoned", file=self.path,
                           block=self.block.name) from None
        except KeyboardInterrupt:
            self.stuck = True   # the worker may still be inside the FMU: never call this instance again
            raise

    def _set_starts(self, starts: dict) -> None:
        if not starts:
            return
        acc = TypedAccess(self.fmu, self.info.version, [(self.info.by_name[n], 1) for n in starts])
        self._run(acc.set(np.array([float(v) for v in starts.values()])))

    def _run(self, calls) -> None:
        for what, fn in calls:
            self._call(what, fn)

    def _typed(self, fn):
        """Run ``fn`` (a conversion) and turn a value the FMI type cannot hold into an FMUError with the time."""
        try:
            return fn()
        except ValueTypeError as e:
            raise FMUError(f"block {self.block.name!r}: {e} at t = {self.t:g} s", file=self.path,
                           block=self.block.name) from None

    def _event_iteration(self) -> None:
        """Iterate ``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates`` to a fixed point (event mode).

        Records the next time event the FMU announces; a request to terminate is refused, since
        the result past it would not be the model's.
        """
        for _ in range(100):
            if self.info.version == 2:
                flags = self._call("NewDiscreteStates", self.fmu.newDiscreteStates)
            else:
                flags = self._call("UpdateDiscreteStates", self.fmu.updateDiscreteStates)
            need, terminate, _nominals, _values, next_defined, next_time = flags[:6]
            if terminate:
                raise FMUError(f"block {self.block.name!r}: the FMU asked to terminate the simulation at "
                               f"t = {self.t:.12g} s (terminateSimulation); meshflight does not continue past it",
                               file=self.path, block=self.block.name)
            self._next_time_event = float(next_time) if next_defined else None
            if not need:
                return
        raise FMUError(f"block {self.block.name!r}: event iteration did not converge in 100 iterations at "
                       f"t = {self.t:.12g} s", file=self.path, block=self.block.name)

    def _handle_event(self, t: float, kind: str) -> np.ndarray:
        """Event mode at t (states already set there): iterate, return to continuous time, re-read the states."""
        self.t = t
        self._call("EnterEventMode", self.fmu.enterEventMode)
        self._event_iteration()
        self._call("EnterContinuousTimeMode", self.fmu.enterContinuousTimeMode)
        self.events.append((float(t), kind))
        return self.get_states()   # reinitialization: the event may have reset them

    # -- values ------------------------------------------------------------------------------
    def set_inputs(self, u: np.ndarray) -> None:
        """Set the inputs, each with its type's FMI function (:mod:`.values`); for model exchange a change
        of a discrete input is an event (the input is set in event mode)."""
        if not self.n_u:
            return
        # a self-sampled FMU's sample at t_k must see the inputs of t_k: its time event there was handled
        # with the inputs held from t_{k-1} (or, at t0, with the start values), so after setting the new
        # inputs iterate once more at t_k (the FMU takes the sample again from the latest values)
        last = self.events[-1] if self.events else (None, None)
        resample = self._initial_inputs_event or (
            self._self_sampled and last[1] == "time" and abs(last[0] - self.t) <= 1e-9 * max(1.0, abs(self.t)))
        self._initial_inputs_event = False
        self._set_inputs(np.asarray(u, float))
        if resample:
            self._call("EnterEventMode", self.fmu.enterEventMode)
            self._event_iteration()
            self._call("EnterContinuousTimeMode", self.fmu.enterContinuousTimeMode)
            self.events.append((float(self.t), "input"))

    def _set_inputs(self, u: np.ndarray) -> None:
        if not self._u_disc.any():
            self._run(self._typed(lambda: self._in_cont.set(u)))
            return
        cont = ~self._u_disc
        if cont.any():
            self._run(self._typed(lambda: self._in_cont.set(u[cont])))
        ud = u[self._u_disc]
        if self._u_disc_last is not None and np.array_equal(ud, self._u_disc_last):
            return
        calls = self._typed(lambda: self._in_disc.set(ud))
        self._call("EnterEventMode", self.fmu.enterEventMode)
        self._run(calls)
        self._event_iteration()
        self._call("EnterContinuousTimeMode", self.fmu.enterContinuousTimeMode)
        self._u_disc_last = ud.copy()
        self.events.append((float(self.t), "input"))

    def get_outputs(self, t: float) -> np.ndarray:
        if not self.n_y:
            return np.zeros(0)
        self.t = t
        return self._typed(lambda: self._out.get(self._call))

    def set_states(self, x: np.ndarray, t: float) -> None:
        """Set time and continuous states (model exchange only)."""
        self.t = t
        self._call("SetTime", lambda: self.fmu.setTime(t))
        self._x[:] = x
        self._call("SetContinuousStates", lambda: self.fmu.setContinuousStates(self._px, self.nx))

    def get_states(self) -> np.ndarray:
        self._call("GetContinuousStates", lambda: self._get_x(self._px, self.nx))
        return self._x.copy()

    def get_derivatives(self, t: float) -> np.ndarray:
        if self.interface != "me":
            vrs = [d.valueReference for _, d in self.info.states]
            return np.asarray(self._call("GetReal", lambda: self._get(vrs) if self.info.version == 2
                                         else self._get(vrs, len(vrs))), float)
        self._call("GetDerivatives", lambda: self._get_dx(self._pdx, self.nx))
        return self._dx.copy()

    def get_indicators(self, t: float, x: np.ndarray) -> np.ndarray:
        """Event indicators at (t, x) (model exchange)."""
        self.set_states(x, t)
        if self.nz:
            self._call("GetEventIndicators", lambda: self.fmu.getEventIndicators(self._pz, self.nz))
        return self._z.copy()

    def do_step(self, t: float, h: float) -> None:
        self.t = t
        if self.interface == "cs":
            self._call("DoStep", lambda: self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h))
            return
        self._advance_me(t, t + h)

    # model exchange ------------------------------------------------------------------------
    def directional(self, unknowns: list[int], knowns: list[int], seed: np.ndarray) -> np.ndarray:
        return np.asarray(self._call("GetDirectionalDerivative",
                                     lambda: self.fmu.getDirectionalDerivative(unknowns, knowns, seed.tolist())), float)

    def free(self) -> None:
        if getattr(self, "stuck", False):
            return   # a worker thread may still be inside this instance (see .watchdog)
        if self.fmu is not None and getattr(self, "_instantiated", False):
            try:
                self.fmu.terminate()
            except Exception:  # noqa: BLE001 - freeing after a failure must not mask it
                pass
            try:
                self.fmu.freeInstance()
            except Exception:  # noqa: BLE001
                pass
            self._instantiated = False


_BY_ENV: "weakref.WeakValueDictionary[int, FmuInstance]" = weakref.WeakValueDictionary()
_ENV = itertools.count(1)
_FMI2_LOGGER: list = []        # one ctypes logger for every instance (fmpy's native proxy keeps one)


def _keep(inst, status, message) -> None:
    if status >= 1:                                      # warnings and worse
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        inst.log[:] = (inst.log + [" ".join(text.split())[:300]])[-5:]


def _fmi2_dispatch(env, name, status, category, message) -> None:
    inst = _BY_ENV.get(env or 0)
    if inst is None:                                     # an FMU fmpy instantiated itself: its usual printout
        from fmpy.fmi2 import printLogMessage
        printLogMessage(env, name, status, category, message)
        return
    _keep(inst, status, message)


def _logger(inst, version: int):
    """FMU log callbacks that keep the last messages of ``inst`` (warnings and errors) instead of printing
    them; returns ``(references to keep alive, instantiate keyword arguments)``.

    FMI 2 loggers are variadic; fmpy's native proxy expands the arguments but keeps a single logger for
    the process, so every instance shares one logger that finds its instance by ``componentEnvironment``.
    """
    if version == 2:
        from ctypes import byref, c_void_p
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        if not _FMI2_LOGGER:
            _FMI2_LOGGER.append(fmi2CallbackLoggerTYPE(_fmi2_dispatch))
        key = next(_ENV)
        _BY_ENV[key] = inst
        cb = fmi2CallbackFunctions()
        cb.logger = _FMI2_LOGGER[0]
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.componentEnvironment = c_void_p(key)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:  # noqa: BLE001 - without the proxy the format string itself is kept
            pass
        return cb, {"callbacks": cb}
    fn = lambda env, status, category, message: _keep(inst, status, message)  # noqa: E731
    return fn, {"logMessage": fn}
