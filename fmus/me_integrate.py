"""Model-exchange integration between communication points, with every FMI 2 / FMI 3 event kind.

:class:`MeIntegration` is mixed into :class:`~.instance.FmuInstance`; see
docs/fmi.md ("Model-exchange events") for what is handled and refused.
"""
from __future__ import annotations

import numpy as np

from meshflight.components.errors import FMUError


class MeIntegration:
    """The ME part of an FMU instance: integrate with inputs held, locate and handle events."""

    EVENT_TOL = 1e-12   # state events are located to this width in time (relative to max(1, |t|))

    def _advance_me(self, t0: float, t1: float) -> None:
        """Integrate over one communication step: in C (:meth:`_integrate_fast`), else :meth:`_integrate`."""
        if (self.nx or self.nz) and self._compiled_me() is not None:
            self._integrate_fast(t0, t1)
        else:
            self._integrate(t0, t1)

    def _integrate(self, t0: float, t1: float) -> None:
        """Integrate the model-exchange FMU from t0 to t1 with inputs held, handling every event.

        DOP853 (rtol 1e-10, atol 1e-12), step by step: the scipy path, taken without a C compiler, with
        ``MESHFLIGHT_FMU_LOOP=python`` and for FMUs with neither continuous states nor event indicators
        (else :meth:`_integrate_fast`); without states each segment is one step (:meth:`_scan_stateless`).  After each accepted step: a sign change of an event indicator is a
        *state event*, located by bisection on the step's dense output to
        ``EVENT_TOL``; the FMU then sees the first time at which the indicator has changed sign.  A
        ``nextEventTime`` ends the integration there (*time event*).  ``completedIntegratorStep``
        after each step may ask for event mode (*step event*).  Every event is followed by the event
        iteration and by re-reading the states, and the integration restarts from there.
        """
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
                t, sign, event = self._scan_stateless(t, x, t_end, sign)
            else:
                t, x, sign, event = self._integrate_dop853(t, x, t_end, sign)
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

    def _scan_stateless(self, t: float, x: np.ndarray, t_end: float, sign: np.ndarray):
        """No states, but indicators may depend on time: ``(t, sign, event)`` after a crossing over
        [t, t_end] (located, event ``"state"``), at t_end after a step event (``completedIntegratorStep``,
        called after the step as after any integrator step, asked for event mode) or at t_end (event None)."""
        zn = self.get_indicators(t_end, x)
        crossed = (sign != 0) & (zn * sign <= 0)
        if crossed.any():
            _, tb = self._locate(lambda tt: x, t, t_end, crossed, sign)
            return tb, sign, "state"
        enter, terminate = self._call("CompletedIntegratorStep", lambda: self.fmu.completedIntegratorStep())[:2]
        if terminate:
            self.t = t_end
            raise FMUError(f"block {self.block.name!r}: the FMU asked to terminate the simulation at "
                           f"t = {t_end:.12g} s (completedIntegratorStep)", file=self.path, block=self.block.name)
        return t_end, np.where(sign == 0, np.sign(zn), sign), ("step" if enter else None)

    def _integrate_dop853(self, t: float, x: np.ndarray, t_end: float, sign: np.ndarray):
        """DOP853 from t towards t_end, step by step: ``(t, x, sign, event)`` at the first state event
        (located), step event (``completedIntegratorStep`` asked for event mode), or t_end (event None)."""
        from scipy.integrate import DOP853

        def f(tt, xx):
            self.set_states(xx, tt)
            return self.get_derivatives(tt)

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
        return t, x, sign, event

    def _integrate_fast(self, t0: float, t1: float) -> None:
        """:meth:`_integrate` with its segments in C (:mod:`.fastme`): the same events, the same semantics.

        The C segment reads the states, locates state events on its own continuous extension (to
        ``EVENT_TOL``, like the scipy path) and returns only at an event or at the segment's end, leaving
        the FMU at the time and states it stopped at (so they are not set again).  Events are handled here
        as in :meth:`_integrate`; after each one the next segment takes the indicators' signs afresh.
        """
        fast = self._fast_me
        last = getattr(self, "_sign_end", None)
        check = last is not None and last.size == self.nz and self.nz > 0
        if check:
            fast.sign[:] = last
        t, x, fresh = t0, None, False          # x None: the next segment reads the states from the FMU
        tol_end = 1e-13 * max(1.0, abs(t1))
        for _ in range(100000):
            te = self._next_time_event
            if te is not None and te <= t + tol_end:          # due now (announced for the present time)
                self.set_states(self.get_states() if x is None else x, t)
                x, check, fresh = self._handle_event(t, "time"), False, True
                continue
            if t >= t1 - tol_end:
                break
            t_end = t1 if te is None or te >= t1 - tol_end else te
            t, x, event = self._integrate_compiled(t, x, t_end, check)
            check, self.t = False, t
            if event is None:
                fresh = False
                if te is not None and abs(t - te) <= tol_end + 1e-13 * abs(t):
                    x, fresh = self._handle_event(t, "time"), True
                continue
            x, fresh = self._handle_event(t, event), True
        else:
            raise FMUError(f"block {self.block.name!r}: more than 100000 events in one communication step at "
                           f"t = {t:.12g} s (chattering)", file=self.path, block=self.block.name)
        if x is None:
            x = self.get_states()
        if t != t1 or fresh:
            self.set_states(x, t1)
        self.t = t1
        if fresh and self.nz:       # the last event changed the indicators: their signs now, at t1
            self._call("GetEventIndicators", lambda: self.fmu.getEventIndicators(self._pz, self.nz))
            fast.sign[:] = np.sign(self._z)
        self._sign_end = fast.sign.copy()

    def _compiled_me(self):
        """The compiled integrator of this instance (:mod:`.fastme`), or None; built once."""
        fast = getattr(self, "_fast_me", False)
        if fast is False:
            from .fastme import CompiledMe
            fast = self._fast_me = CompiledMe.build(self)
        return fast

    def _integrate_compiled(self, t: float, x, t_end: float, check_last: bool = False):
        """One segment in C: ``(t, x, event)`` with event ``"state"``, ``"step"`` or None (see
        :meth:`.fastme.CompiledMe.integrate`); a failed call, a step size underflow and a request to
        terminate are errors naming the block."""
        rc, tn, xn, event, terminate, call = self._fast_me.integrate(t, x, t_end, check_last)
        if rc == -1:
            raise FMUError(f"block {self.block.name!r}: {self.fmi}{call} failed at t = {tn:.12g} s (compiled "
                           "integrator)" + self.last_log(), file=self.path, block=self.block.name)
        if rc:
            raise FMUError(f"block {self.block.name!r}: integrating the model-exchange FMU failed at "
                           f"t = {tn:.12g} s (step size underflow)", file=self.path, block=self.block.name)
        if terminate:
            self.t = tn
            raise FMUError(f"block {self.block.name!r}: the FMU asked to terminate the simulation at "
                           f"t = {tn:.12g} s (completedIntegratorStep)", file=self.path, block=self.block.name)
        return tn, xn, event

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
