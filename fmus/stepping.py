"""Stepping FMUs through fmpy: one instance, a group of FmuBlocks, and their Jacobians.

:class:`FmuGroup` is what the co-simulation master's batch delegates to for
FmuBlocks (``_Group`` calls ``block.numeric_group``).  Per communication
step [t_k, t_k + h]:

* ``outputs(t_k)``: set the inputs of t_k, read the outputs (coupling
  ``direct``), or return the outputs read right after the previous doStep
  (coupling ``after_step``, the Jacobi convention of libcosim and fmpy.ssp);
* ``advance(t_k)``: with the inputs of t_k held, ``doStep(t_k, h)`` for
  co-simulation, or integrate the model-exchange FMU over the step
  (scipy DOP853, rtol 1e-10 — inputs are held, so the step is smooth).

Every failing FMI call raises :class:`~meshflight.errors.FMUError` naming
the FMU, the call, its status and the simulation time.
"""
from __future__ import annotations

import atexit
import ctypes
import os
import shutil
import warnings
import weakref

import numpy as np

from meshflight.components.errors import FMUError

_UNZIPPED: dict[tuple[str, float], str] = {}
_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


def _unzip(path: str) -> str:
    key = (path, os.path.getmtime(path))
    d = _UNZIPPED.get(key)
    if d is None or not os.path.isdir(d):
        from fmpy import extract
        d = _UNZIPPED[key] = extract(path)
    return d


@atexit.register
def _cleanup() -> None:
    for d in _UNZIPPED.values():
        shutil.rmtree(d, ignore_errors=True)


class FmuInstance:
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
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        from fmpy.fmi3 import FMU3Model, FMU3Slave
        self.block, info = block, block.info
        self.info, self.path, self.t = info, info.path, 0.0
        self.interface = interface or block.interface
        md = info.md
        kind = md.coSimulation if self.interface == "cs" else md.modelExchange
        cls = {(2, "cs"): FMU2Slave, (2, "me"): FMU2Model, (3, "cs"): FMU3Slave, (3, "me"): FMU3Model}
        cls = cls[(info.version, self.interface)]
        self.fmi = "fmi2" if info.version == 2 else "fmi3"
        kw = dict(guid=md.guid, unzipDirectory=_unzip(self.path), modelIdentifier=kind.modelIdentifier,
                  instanceName=instance_name or block.name)
        self.fmu = None
        self.fmu = self._call("Instantiate", lambda: cls(**kw))
        self._call("Instantiate", self.fmu.instantiate)
        self._instantiated = True
        self.vr_u = np.array([v.valueReference for p in block.input_ports.values() for v, _ in p["vars"]], np.uint32)
        self.vr_y = np.array([v.valueReference for p in block.output_ports.values() for v, _ in p["vars"]], np.uint32)
        self.n_u = sum(p["size"] for p in block.input_ports.values())
        # discrete inputs of a model-exchange FMU may only be set in event mode (FMI 2.0 §3.2.3, FMI 3.0 §3.2)
        disc = [(v.variability == "discrete", n) for p in block.input_ports.values() for v, n in p["vars"]]
        self._u_disc_var = np.array([d for d, _ in disc], bool)
        self._u_disc = np.array([d for d, n in disc for _ in range(n)], bool)
        self._u_disc_last: np.ndarray | None = None
        self.n_y = sum(p["size"] for p in block.output_ports.values())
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
        if self.interface == "me":
            self.nz = int(md.numberOfEventIndicators or 0)
            self._z = np.zeros(self.nz)
            self._pz = self._z.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
            self._event_iteration()
            self._call("EnterContinuousTimeMode", self.fmu.enterContinuousTimeMode)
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
    def _call(self, what: str, fn):
        try:
            return fn()
        except FMUError:
            raise
        except Exception as e:  # noqa: BLE001 - fmpy raises FMICallException or plain Exception
            status = getattr(e, "status", None)
            st = _STATUS[status] if isinstance(status, int) and 0 <= status < len(_STATUS) else "failed"
            func = getattr(e, "function", None) or f"{self.fmi}{what}"
            raise FMUError(f"block {self.block.name!r}: {func} returned {st} at t = {self.t:g} s"
                           + ("" if status is not None else f" ({e})"), file=self.path, block=self.block.name) from None

    def _set_starts(self, starts: dict) -> None:
        if not starts:
            return
        vrs = [self.info.by_name[n].valueReference for n in starts]
        vals = [float(v) for v in starts.values()]
        self._call("SetReal" if self.info.version == 2 else "SetFloat64",
                   lambda: (self.fmu.setReal if self.info.version == 2 else self.fmu.setFloat64)(vrs, vals))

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
        """Set the inputs; for model exchange, a change of a discrete input is an event (set in event mode)."""
        if not self.n_u:
            return
        what = "SetReal" if self.info.version == 2 else "SetFloat64"
        u = np.asarray(u, float)
        if self.interface != "me" or not self._u_disc.any():
            self._call(what, lambda: self._set(self.vr_u.tolist(), u.tolist()))
            return
        cont, cont_var = ~self._u_disc, ~self._u_disc_var
        if cont.any():
            self._call(what, lambda: self._set(self.vr_u[cont_var].tolist(), u[cont].tolist()))
        ud = u[self._u_disc]
        if self._u_disc_last is not None and np.array_equal(ud, self._u_disc_last):
            return
        self._call("EnterEventMode", self.fmu.enterEventMode)
        self._call(what, lambda: self._set(self.vr_u[self._u_disc_var].tolist(), ud.tolist()))
        self._event_iteration()
        self._call("EnterContinuousTimeMode", self.fmu.enterContinuousTimeMode)
        self._u_disc_last = ud.copy()
        self.events.append((float(self.t), "input"))

    def get_outputs(self, t: float) -> np.ndarray:
        if not self.n_y:
            return np.zeros(0)
        self.t = t
        if self.info.version == 2:
            return np.asarray(self._call("GetReal", lambda: self._get(self.vr_y.tolist())), float)
        return np.asarray(self._call("GetFloat64", lambda: self._get(self.vr_y.tolist(), self.n_y)), float)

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
        self._integrate(t, t + h)

    # model exchange ------------------------------------------------------------------------
    EVENT_TOL = 1e-12   # state events are located to this width in time (relative to max(1, |t|))

    def _integrate(self, t0: float, t1: float) -> None:
        """Integrate the model-exchange FMU from t0 to t1 with inputs held, handling every event.

        DOP853 (rtol 1e-10, atol 1e-12), step by step.  After each accepted step: a sign change of an
        event indicator is a *state event*, located by bisection on the step's dense output to
        ``EVENT_TOL``; the FMU then sees the first time at which the indicator has changed sign.  A
        ``nextEventTime`` ends the integration there (*time event*).  ``completedIntegratorStep``
        after each step may ask for event mode (*step event*).  Every event is followed by the event
        iteration and by re-reading the states, and the integration restarts from there.
        """
        from scipy.integrate import DOP853

        def f(tt, x):
            self.set_states(x, tt)
            return self.get_derivatives(tt)

        t = t0
        x = self.get_states()
        sign = np.sign(self.get_indicators(t, x))
        last = getattr(self, "_sign_end", None)
        if last is not None and np.any((last != 0) & (sign * last < 0)):
            # an indicator changed sign across the communication point (the inputs jumped): an event at t0
            x = self._handle_event(t, "state")
            sign = np.sign(self.get_indicators(t, x))
        tol_end = 1e-13 * max(1.0, abs(t1))
        for _ in range(100000):
            te = self._next_time_event
            if te is not None and te <= t + tol_end:          # due now (announced for the present time)
                self.set_states(x, t)
                x = self._handle_event(t, "time")
                sign = np.sign(self.get_indicators(t, x))
                continue
            if t >= t1 - tol_end:
                break
            t_end = t1 if te is None or te >= t1 - tol_end else te
            if self.nx == 0:
                # no states: indicators can still depend on time; look for a crossing over [t, t_end]
                zn = self.get_indicators(t_end, x)
                crossed = (sign != 0) & (zn * sign <= 0)
                if crossed.any():
                    _, tb = self._locate(lambda tt: x, t, t_end, crossed, sign)
                    t, event = tb, "state"
                else:
                    sign = np.where(sign == 0, np.sign(zn), sign)
                    t, event = t_end, None
            else:
                solver = DOP853(f, t, x, t_end, rtol=1e-10, atol=1e-12)
                event = None
                while solver.status == "running":
                    solver.step()
                    if solver.status == "failed":
                        raise FMUError(f"block {self.block.name!r}: integrating the model-exchange FMU failed at "
                                       f"t = {solver.t:.12g} s", file=self.path, block=self.block.name)
                    tn, xn = solver.t, solver.y.copy()
                    zn = self.get_indicators(tn, xn)
                    crossed = (sign != 0) & (zn * sign <= 0)
                    if crossed.any():
                        ta, tb = self._locate(solver.dense_output(), solver.t_old, tn, crossed, sign)
                        x = solver.dense_output()(tb)
                        t, event = tb, "state"
                        break
                    # an indicator that started at zero takes the sign it leaves with, without an event
                    sign = np.where(sign == 0, np.sign(zn), sign)
                    self.set_states(xn, tn)
                    enter, terminate = self._call("CompletedIntegratorStep",
                                                  lambda: self.fmu.completedIntegratorStep())[:2]
                    if terminate:
                        self.t = tn
                        raise FMUError(f"block {self.block.name!r}: the FMU asked to terminate the simulation at "
                                       f"t = {tn:.12g} s (completedIntegratorStep)", file=self.path,
                                       block=self.block.name)
                    t, x = tn, xn
                    if enter:
                        event = "step"
                        break
            if event is None:
                self.set_states(x, t)
                if self._next_time_event is not None and abs(t - self._next_time_event) <= tol_end + 1e-13 * abs(t):
                    x = self._handle_event(t, "time")
                    sign = np.sign(self.get_indicators(t, x))
                continue
            self.set_states(x, t)
            x = self._handle_event(t, event)
            sign = np.sign(self.get_indicators(t, x))
        else:
            raise FMUError(f"block {self.block.name!r}: more than 100000 events in one communication step at "
                           f"t = {t:.12g} s (chattering)", file=self.path, block=self.block.name)
        self.set_states(x, t1)
        self._sign_end = np.where(sign == 0, np.sign(self.get_indicators(t1, x)), sign)

    def _locate(self, dense, ta: float, tb: float, crossed: np.ndarray, sign: np.ndarray) -> tuple[float, float]:
        """Bracket [ta, tb] of the first sign change among ``crossed`` indicators, narrowed to EVENT_TOL."""
        tol = self.EVENT_TOL * max(1.0, abs(tb))
        while tb - ta > tol:
            tm = 0.5 * (ta + tb)
            zm = self.get_indicators(tm, dense(tm))
            if np.any(crossed & (zm * sign <= 0)):
                tb = tm
            else:
                ta = tm
        return ta, tb

    def directional(self, unknowns: list[int], knowns: list[int], seed: np.ndarray) -> np.ndarray:
        return np.asarray(self._call("GetDirectionalDerivative",
                                     lambda: self.fmu.getDirectionalDerivative(unknowns, knowns, seed.tolist())), float)

    def free(self) -> None:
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

    def outputs(self, t: float, sig: np.ndarray, theta) -> None:
        for i, inst in enumerate(self.instances):
            if self.after[i] and self.cached[i] is not None:
                sig[self.out_idx[i]] = self.cached[i]
                continue
            inst.set_inputs(sig[self.in_idx[i]])
            sig[self.out_idx[i]] = inst.get_outputs(t)

    def advance(self, t: float, sig: np.ndarray, theta) -> None:
        for i, inst in enumerate(self.instances):
            inst.set_inputs(sig[self.in_idx[i]])
            inst.do_step(t, self.h)
            if self.after[i]:
                self.cached[i] = inst.get_outputs(t + self.h)

    def close(self) -> None:
        self._finalizer()


def _free_all(instances) -> None:
    for inst in instances:
        inst.free()


def linearize_fmu(block, xc: np.ndarray, u: np.ndarray) -> dict:
    """Jacobians of an FmuBlock at (xc, u): directional derivatives if provided, else central differences.

    Directional derivatives are trusted only after a check: the first time a block is
    linearized they are compared with central differences at the operating point, and if any
    entry disagrees (beyond ``1e-4 (1 + |J|)`` plus the differences' rounding error) meshflight
    warns, naming the entry, and uses central differences for that block from then on
    (``block.jacobian_method`` becomes ``"central"``).

    Returns the matrices of :meth:`~meshflight.components.base.CompiledBlock.affine`
    — ``dxc = Acc xc + Bc u + f0``, ``y = Cc xc + D u + y0`` (offsets chosen so
    the affine model is exact at the operating point) — plus ``method``.
    """
    info = block.info
    nx, nu = block.n_cont, sum(p.size for p in block.inputs.values())
    if len(info.states) and not nx:
        raise FMUError(f"block {block.name!r}: the FMU's states are not exposed; it cannot be linearized",
                       file=info.path, block=block.name)
    iface = "me" if "me" in info.interfaces() else block.interface
    state_names = [s.name for s, _ in info.states]

    def instance(x, uu):
        starts = dict(zip(state_names, map(float, x))) if iface == "cs" else {}
        inst = FmuInstance(block, f"{block.name}_lin", starts, interface=iface)
        inst.set_inputs(uu)
        if iface == "me" and nx:
            inst.set_states(x, 0.0)
        return inst

    inst = instance(xc, u)
    try:
        y0 = inst.get_outputs(0.0)
        f0 = inst.get_derivatives(0.0) if nx else np.zeros(0)
        ny = y0.size
        z0 = np.concatenate([xc, u])
        method = block.jacobian_method
        if method == "directional":
            J = _directional_jacobian(block, inst, nx, nu, ny)
            if not getattr(block, "_directional_checked", False):
                Jc, steps = _central_jacobian(inst, instance, iface, nx, z0)
                inst.set_inputs(u)
                if nx and iface == "me":
                    inst.set_states(xc, 0.0)
                scale = np.abs(np.concatenate([f0, y0]))[:, None]
                tol = 1e-4 * (1.0 + np.abs(Jc)) + 1e3 * np.finfo(float).eps * (1.0 + scale) / steps[None, :]
                bad = np.abs(J - Jc) > tol
                block._directional_checked = True
                if bad.any():
                    i, j = np.argwhere(bad)[0]
                    rows = [f"der({n})" for n in state_names[:nx]] + [v.name for p in block.output_ports.values()
                                                                        for v, _ in p["vars"]]
                    cols = state_names[:nx] + [v.name for p in block.input_ports.values() for v, _ in p["vars"]]
                    warnings.warn(f"block {block.name!r} ({os.path.basename(info.path)}): the FMU's directional "
                                  f"derivative d {rows[i]} / d {cols[j]} = {J[i, j]:.6g} disagrees with central "
                                  f"differences ({Jc[i, j]:.6g}) at the operating point ({int(bad.sum())} of "
                                  f"{bad.size} entries disagree); using central differences for this block",
                                  stacklevel=3)
                    block.jacobian_method = method = "central"
                    J = Jc
        else:
            J, _ = _central_jacobian(inst, instance, iface, nx, z0)
    finally:
        inst.free()
    Acc, Bc, Cc, D = J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:]
    return dict(Acc=Acc, Acd=np.zeros((nx, 0)), Bc=Bc, Adc=np.zeros((0, nx)), Add=np.zeros((0, 0)),
                Bd=np.zeros((0, nu)), Cc=Cc, Cd=np.zeros((ny, 0)), D=D,
                f0=f0 - Acc @ xc - Bc @ u, g0=np.zeros(0), y0=y0 - Cc @ xc - D @ u, method=method)


def _directional_jacobian(block, inst, nx: int, nu: int, ny: int) -> np.ndarray:
    info = block.info
    unknowns = [d.valueReference for _, d in info.states] + inst.vr_y.tolist()
    knowns = [s.valueReference for s, _ in info.states] + inst.vr_u.tolist()
    J = np.zeros((nx + ny, nx + nu))
    for j in range(nx + nu):
        J[:, j] = inst.directional(unknowns, [knowns[j]], np.ones(1))
    return J


def _central_jacobian(inst, instance, iface: str, nx: int, z0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """∂(ẋ, y)/∂(x, u) by central differences, step 1e-6·max(1, |z|); also returns the steps."""
    cols_all, steps = [], np.zeros(z0.size)
    for j in range(z0.size):
        step = steps[j] = 1e-6 * max(1.0, abs(z0[j]))
        cols = []
        for sgn in (1.0, -1.0):
            z = z0.copy()
            z[j] += sgn * step
            if iface == "me":
                inst.set_inputs(z[nx:])
                if nx:
                    inst.set_states(z[:nx], 0.0)
                cols.append(np.concatenate([inst.get_derivatives(0.0) if nx else np.zeros(0), inst.get_outputs(0.0)]))
            else:
                other = instance(z[:nx], z[nx:])
                try:
                    cols.append(np.concatenate([other.get_derivatives(0.0) if nx else np.zeros(0),
                                                other.get_outputs(0.0)]))
                finally:
                    other.free()
        cols_all.append((cols[0] - cols[1]) / (2 * step))
    n_rows = cols_all[0].size if cols_all else nx + inst.n_y
    J = np.column_stack(cols_all) if cols_all else np.zeros((n_rows, 0))
    return J, steps
