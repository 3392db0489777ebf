"""Jacobians of an FmuBlock: directional derivatives (cross-checked once), or differences through the FMU.

Used by :meth:`~.block.FmuBlock.linearize_block`.  The block is linearized
through the interface it runs with:

* **model exchange**: one instance; states and inputs are set, derivatives
  and outputs read (``fmi2SetContinuousStates`` / ``fmi2GetDerivatives``).
* **co-simulation**: a state can be set only through its start value, so a
  state column is evaluated on a fresh instance started at the perturbed
  state (states with ``initial="calculated"`` cannot be, and are refused);
  input columns are evaluated on the operating-point instance, restored
  before each evaluation with ``fmi2SetFMUstate`` to the state saved at the
  operating point (setting an input may change a CS FMU's internal state).
  A co-simulation FMU with states that cannot get and set its state
  (``canGetAndSetFMUstate="false"``) and has no directional derivatives is
  refused: it declares no way of being evaluated at one operating point
  twice.  A CS FMU that declares no states is first probed for hidden ones
  (:func:`_probe_hidden_states`), then differenced on fresh instances.  (The one-time cross-check of provided directional derivatives of
  such an FMU uses fresh instances for its input columns too.)

Outputs that alias a state (same value reference and type: FMI 2 alias
variables) are recognized: their rows are exactly C = e_k, D = 0, whatever
the FMU's directional derivatives say.  Integer, Boolean and Enumeration
signals are piecewise constant: their rows and columns are zero (they are
not perturbed).  With a Float32 input or output the difference step is
1e-3·max(1, |z|) instead of 1e-6·max(1, |z|) (float32 rounds at 6e-8).
"""
from __future__ import annotations

import os
import warnings

import numpy as np

from meshflight.components.errors import FMUError

from .instance import FmuInstance


def _labels(block):
    states = [s.name for s, _ in block.info.states][: block.n_cont]
    rows = [f"der({n})" for n in states] + [v.name for p in block.output_ports.values() for v, n in p["vars"]
                                            for _ in range(n)]
    cols = states + [v.name for p in block.input_ports.values() for v, n in p["vars"] for _ in range(n)]
    return rows, cols


def _kinds(block):
    """Per row and per column: True for a float signal (perturbed / differentiated), and the Float32 flag."""
    nx = block.n_cont
    out = [v.type for p in block.output_ports.values() for v, n in p["vars"] for _ in range(n)]
    inp = [v.type for p in block.input_ports.values() for v, n in p["vars"] for _ in range(n)]
    floats = ("Real", "Float64", "Float32")
    rows = np.array([True] * nx + [t in floats for t in out], bool)
    cols = np.array([True] * nx + [t in floats for t in inp], bool)
    return rows, cols, "Float32" in out or "Float32" in inp


def _aliases(block) -> dict[int, int]:
    """Output row (within y) -> state index, for outputs sharing a state's value reference and type."""
    sv = {(s.valueReference, s.type): k for k, (s, _) in enumerate(block.info.states[: block.n_cont])}
    out, r = {}, 0
    for p in block.output_ports.values():
        for v, n in p["vars"]:
            if n == 1 and (v.valueReference, v.type) in sv:
                out[r] = sv[(v.valueReference, v.type)]
            r += n
    return out


class _Evaluator:
    """F(z) = [ẋ; y] at z = (x, u) through the block's own interface (see module docstring)."""

    def __init__(self, block, xc: np.ndarray, u: np.ndarray, need_differences: bool, need_state: bool):
        self.block, self.info, self.nx = block, block.info, block.n_cont
        self.iface = block.interface
        self.names = [s.name for s, _ in self.info.states][: self.nx]
        self.xc, self.u = xc, u
        self.saved = None
        if self.iface == "cs" and need_differences:
            if need_state and not self.info.can_get_set_state("cs"):
                raise FMUError(f"block {block.name!r}: the co-simulation FMU provides neither directional "
                               "derivatives nor get/set FMU state (canGetAndSetFMUstate=\"false\"), so it cannot "
                               "be linearized through its own interface", file=self.info.path, block=block.name)
            fixed = [s.name for s, _ in self.info.states[: self.nx] if s.initial not in ("exact", "approx")]
            if fixed:
                raise FMUError(f"block {block.name!r}: state {fixed[0]!r} of the co-simulation FMU has no settable "
                               "start value (initial=\"calculated\"), so it cannot be perturbed for the "
                               "linearization", file=self.info.path, block=block.name)
        self.inst = self._instance(xc, u)
        if self.iface == "cs" and need_differences and self.info.can_get_set_state("cs"):
            self.saved = self.inst._call("GetFMUstate", self.inst.fmu.getFMUState)

    def _instance(self, x, u):
        starts = dict(zip(self.names, map(float, x))) if self.iface == "cs" else {}
        inst = FmuInstance(self.block, f"{self.block.name}_lin", starts, interface=self.iface)
        try:
            inst.set_inputs(u)
            if self.iface == "me" and self.nx:
                inst.set_states(x, 0.0)
        except Exception:
            inst.free()
            raise
        return inst

    @staticmethod
    def _read(inst, nx):
        return np.concatenate([inst.get_derivatives(0.0) if nx else np.zeros(0), inst.get_outputs(0.0)])

    def __call__(self, z: np.ndarray) -> np.ndarray:
        nx = self.nx
        if self.iface == "me":
            self.inst.set_inputs(z[nx:])
            if nx:
                self.inst.set_states(z[:nx], 0.0)
            return self._read(self.inst, nx)
        if np.array_equal(z[:nx], self.xc) and self.saved is not None:
            self.inst._call("SetFMUstate", lambda: self.inst.fmu.setFMUState(self.saved))
            self.inst.set_inputs(z[nx:])
            return self._read(self.inst, nx)
        other = self._instance(z[:nx], z[nx:])
        try:
            return self._read(other, nx)
        finally:
            other.free()

    def restore(self) -> None:
        """Back to the operating point (for the directional derivatives after a cross-check)."""
        if self.saved is not None:
            self.inst._call("SetFMUstate", lambda: self.inst.fmu.setFMUState(self.saved))
        self.inst.set_inputs(self.u)
        if self.iface == "me" and self.nx:
            self.inst.set_states(self.xc, 0.0)

    def free(self) -> None:
        if self.saved is not None:
            try:
                self.inst.fmu.freeFMUState(self.saved)
            except Exception:  # noqa: BLE001 - freeing must not mask the result or an earlier error
                pass
            self.saved = None
        self.inst.free()


def linearize_fmu(block, xc: np.ndarray, u: np.ndarray) -> dict:
    """Jacobians of an FmuBlock at (xc, u): directional derivatives if provided, else central differences.

    Directional derivatives are trusted only after a check: the first time a block is
    linearized they are compared with central differences at the operating point, and if any
    entry disagrees (beyond ``1e-4 (1 + |J|)`` plus the differences' rounding error) meshflight
    warns, naming the entry, and uses central differences for that block from then on
    (``block.jacobian_method`` becomes ``"central"``).  See the module docstring for the
    interfaces, alias outputs and typed signals.

    Returns the matrices of :meth:`~meshflight.components.base.CompiledBlock.affine`
    — ``dxc = Acc xc + Bc u + f0``, ``y = Cc xc + D u + y0`` (offsets chosen so
    the affine model is exact at the operating point) — plus ``method``.
    """
    info = block.info
    nx, nu = block.n_cont, sum(p.size for p in block.inputs.values())
    if len(info.states) and not nx:
        raise FMUError(f"block {block.name!r}: the FMU's states are not exposed; it cannot be linearized",
                       file=info.path, block=block.name)
    if block.interface == "cs" and not nx and not info.states and nu:
        _probe_hidden_states(block, u)
    method = block.jacobian_method
    check = method == "directional" and not getattr(block, "_directional_checked", False)
    ev = _Evaluator(block, xc, u, need_differences=method != "directional" or check,
                    need_state=method != "directional" and nx > 0)
    try:
        F0 = ev(np.concatenate([xc, u]))
        f0, y0 = F0[:nx], F0[nx:]
        ny = y0.size
        z0 = np.concatenate([xc, u])
        if method == "directional":
            J = _directional_jacobian(block, ev, nx, nu, ny)
            if check:
                Jc, steps = _central_jacobian(block, ev, z0)
                ev.restore()
                block._directional_checked = True
                if _disagree(block, J, Jc, steps, F0):
                    block.jacobian_method = method = "central"
                    J = Jc
        else:
            J, _ = _central_jacobian(block, ev, z0)
    finally:
        ev.free()
    Acc, Bc, Cc, D = J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:]
    return dict(Acc=Acc, Acd=np.zeros((nx, 0)), Bc=Bc, Adc=np.zeros((0, nx)), Add=np.zeros((0, 0)),
                Bd=np.zeros((0, nu)), Cc=Cc, Cd=np.zeros((ny, 0)), D=D,
                f0=f0 - Acc @ xc - Bc @ u, g0=np.zeros(0), y0=y0 - Cc @ xc - D @ u, method=method)


def _probe_hidden_states(block, u: np.ndarray) -> None:
    """Refuse a CS FMU that declares no states but has some: its outputs move over a doStep with inputs held.

    The effect of an input change is compared before and after one ``doStep`` of the FMU's
    step h (two fresh instances, inputs u and u + δ): a static map gives the same output
    difference at both times; a hidden state (the FMU lists no ModelStructure/Derivatives)
    makes them differ, and linearizing it as y = D u would silently drop its dynamics.
    Differences cancel what time alone does (a source inside the FMU).
    """
    _, cols, f32 = _kinds(block)
    delta = np.where(cols, (1e-3 if f32 else 1e-4) * np.maximum(1.0, np.abs(u)), 0.0)
    if not delta.any():
        return
    before, after = [], []
    for uu in (u, u + delta):
        inst = FmuInstance(block, f"{block.name}_probe", interface="cs")
        try:
            inst.set_inputs(uu)
            before.append(inst.get_outputs(0.0))
            inst.do_step(0.0, block.step_size)
            inst.set_inputs(uu)
            after.append(inst.get_outputs(block.step_size))
        finally:
            inst.free()
    d0, d1 = before[1] - before[0], after[1] - after[0]
    scale = np.max(np.abs(np.concatenate([d0, d1, [0.0]])))
    if scale and np.max(np.abs(d1 - d0)) > 1e-6 * scale:
        raise FMUError(f"block {block.name!r}: the co-simulation FMU declares no states (no ModelStructure/"
                       f"Derivatives), but the effect of its inputs on its outputs changes over one doStep of "
                       f"{block.step_size:g} s: it has hidden states, and linearizing it as y = D u would be "
                       "wrong", file=block.info.path, block=block.name)


def _disagree(block, J, Jc, steps, F0) -> bool:
    """Warn (naming the first entry) and return True when directional derivatives disagree with differences."""
    tol = 1e-4 * (1.0 + np.abs(Jc)) + 1e3 * np.finfo(float).eps * (1.0 + np.abs(F0)[:, None]) / steps[None, :]
    bad = np.abs(J - Jc) > tol
    if not bad.any():
        return False
    i, j = np.argwhere(bad)[0]
    rows, cols = _labels(block)
    warnings.warn(f"block {block.name!r} ({os.path.basename(block.info.path)}): the FMU's directional "
                  f"derivative d {rows[i]} / d {cols[j]} = {J[i, j]:.6g} disagrees with central "
                  f"differences ({Jc[i, j]:.6g}) at the operating point ({int(bad.sum())} of "
                  f"{bad.size} entries disagree); using central differences for this block", stacklevel=4)
    return True


def _exact_rows(block, J: np.ndarray) -> np.ndarray:
    """Rows of alias outputs set to e_k exactly; rows and columns of discrete-valued signals zeroed."""
    nx = block.n_cont
    rows, cols, _ = _kinds(block)
    J[~rows, :] = 0.0
    J[:, ~cols] = 0.0
    for r, k in _aliases(block).items():
        J[nx + r, :] = 0.0
        J[nx + r, k] = 1.0
    return J


def _directional_jacobian(block, ev: _Evaluator, nx: int, nu: int, ny: int) -> np.ndarray:
    info, inst = block.info, ev.inst
    unknowns = [d.valueReference for _, d in info.states][:nx] + inst.vr_y.tolist()
    knowns = [s.valueReference for s, _ in info.states][:nx] + inst.vr_u.tolist()
    _, cols, _ = _kinds(block)
    J = np.zeros((nx + ny, nx + nu))
    if len(knowns) != nx + nu or len(unknowns) != nx + ny:
        raise FMUError(f"block {block.name!r}: directional derivatives of array variables are not supported",
                       file=info.path, block=block.name)
    for j in range(nx + nu):
        if cols[j]:
            J[:, j] = inst.directional(unknowns, [knowns[j]], np.ones(1))
    return _exact_rows(block, J)


def _central_jacobian(block, ev: _Evaluator, z0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """∂(ẋ, y)/∂(x, u) by central differences through the FMU; also returns the steps."""
    _, cols, f32 = _kinds(block)
    rel = 1e-3 if f32 else 1e-6
    steps = rel * np.maximum(1.0, np.abs(z0))
    F0 = None
    J_cols = []
    for j in range(z0.size):
        if not cols[j]:
            F0 = ev(z0) if F0 is None else F0
            J_cols.append(np.zeros(F0.size))
            continue
        zp, zm = z0.copy(), z0.copy()
        zp[j] += steps[j]
        zm[j] -= steps[j]
        J_cols.append((ev(zp) - ev(zm)) / (2 * steps[j]))
    n_rows = block.n_cont + ev.inst.n_y
    J = np.column_stack(J_cols) if J_cols else np.zeros((n_rows, 0))
    return _exact_rows(block, J), steps


def linearize_discrete_fmu(block, xc: np.ndarray, xd: np.ndarray, u: np.ndarray) -> dict:
    """One-step map of a co-simulation FMU with discrete states, through its own ``doStep``.

    ``xd⁺ = Add xd + Bd u + g0`` (after one ``doStep`` of the FMU's step h) and
    ``y = Cd xd + D u + y0`` (before it), by central differences (step 1e-6·max(1, |z|)):
    a discrete-state column on a fresh instance started at the perturbed state, an input
    column on the operating-point instance restored with ``fmi2SetFMUstate`` before each
    evaluation.  Refused when the FMU cannot get and set its state, and for FMUs with
    continuous states too (their coupling to the discrete part is not modelled).
    """
    info, nd = block.info, block.n_disc
    nu = sum(p.size for p in block.inputs.values())
    if block.n_cont:
        raise FMUError(f"block {block.name!r}: the co-simulation FMU has continuous and discrete states; only "
                       "purely discrete ones are linearized through doStep", file=info.path, block=block.name)
    if not info.can_get_set_state("cs"):
        raise FMUError(f"block {block.name!r}: the sampled co-simulation FMU cannot get and set its state "
                       "(canGetAndSetFMUstate=\"false\"), so its step cannot be linearized through doStep",
                       file=info.path, block=block.name)
    names = [v.name for v in block.discrete_vars]
    vrs = [v.valueReference for v in block.discrete_vars]
    h = block.step_size

    def start(x):
        return FmuInstance(block, f"{block.name}_lin", dict(zip(names, map(float, x))))

    def read(inst, uu):
        inst.set_inputs(uu)
        y = inst.get_outputs(0.0)
        inst.do_step(0.0, h)
        xn = np.asarray(inst._call("GetReal", lambda: inst._get(vrs) if info.version == 2
                                   else inst._get(vrs, len(vrs))), float)
        return np.concatenate([xn, y])

    base = start(xd)
    saved = base._call("GetFMUstate", base.fmu.getFMUState)
    try:
        def F(z):
            if np.array_equal(z[:nd], xd):
                base._call("SetFMUstate", lambda: base.fmu.setFMUState(saved))
                return read(base, z[nd:])
            other = start(z[:nd])
            try:
                return read(other, z[nd:])
            finally:
                other.free()

        z0 = np.concatenate([xd, u])
        F0 = F(z0)
        _, cols, f32 = _kinds(block)
        cols = np.concatenate([np.ones(nd, bool), cols[block.n_cont:]])
        steps = (1e-3 if f32 else 1e-6) * np.maximum(1.0, np.abs(z0))
        J = np.zeros((F0.size, z0.size))
        for j in np.flatnonzero(cols):
            zp, zm = z0.copy(), z0.copy()
            zp[j] += steps[j]
            zm[j] -= steps[j]
            J[:, j] = (F(zp) - F(zm)) / (2 * steps[j])
    finally:
        try:
            base.fmu.freeFMUState(saved)
        except Exception:  # noqa: BLE001 - freeing must not mask the result
            pass
        base.free()
    rows, _, _ = _kinds(block)
    J[nd:][~rows[block.n_cont:]] = 0.0
    Add, Bd, Cd, D = J[:nd, :nd], J[:nd, nd:], J[nd:, :nd], J[nd:, nd:]
    ny = F0.size - nd
    return dict(Acc=np.zeros((0, 0)), Acd=np.zeros((0, nd)), Bc=np.zeros((0, nu)), Adc=np.zeros((nd, 0)),
                Add=Add, Bd=Bd, Cc=np.zeros((ny, 0)), Cd=Cd, D=D, f0=np.zeros(0),
                g0=F0[:nd] - Add @ xd - Bd @ u, y0=F0[nd:] - Cd @ xd - D @ u, method="central")
