"""Trim: an operating point of a whole diagram (issue 16).

A trim is a point (xc, xd, u) of every block at which the diagram is in a
steady motion:

* ``hover``     every continuous state at rest, ẋ = 0;
* ``straight``  the positions move at the earth-frame velocity V·d (d a unit
  direction), everything else at rest — the pose states of the vehicles
  (``position``, ``heading``) and of the leader's ``ReferenceFilter`` are the
  *drift states*, whose rate is prescribed instead of zero;
* ``turn``      a coordinated turn at yaw rate Ω in the rotating-frame
  formulation: every ``frame_rate`` input of the diagram (the turning frame
  of :class:`~meshflight.components.uav_nonlinear.YamahaR50Nonlinear`) reads
  Ω and the whole formation is an equilibrium of that frame, so the
  linearization at the trim is constant in time.

Discrete states satisfy x_d⁺ = x_d; channels sit in their "received" mode;
time sources are evaluated at ``time``.  The whole diagram is written once
as casadi symbols (blocks in the master's feedthrough order), and the
equations are solved with IPOPT (shipped with casadi) as the nearest point to
the initial condition that satisfies them, first without and then with the
blocks' validity ranges (:meth:`validity_bounds`).  The result is certified
or refused: the largest residual must be ≤ ``tol`` (1e-9), a straight motion
must be *steady* (the equations stay satisfied as the drift states move:
J·ż = 0), and a solution outside a block's validity range is an
:class:`~meshflight.errors.AnalysisError` naming the block and the state.

:class:`Trim` is a ``dict`` ``{block: (xc, xd, u)}``, so
``linearize(d, op=trim)`` linearizes there.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.channels import mode_semantics
from meshflight.components.errors import AnalysisError
from meshflight.components.stepping import BlackBox

#: drift states: (block type, state) → how its rate follows the motion (velocity V [x y z], heading rate)
_DRIFT = {
    ("YamahaR50", "position"): lambda v, r: v,
    ("YamahaR50", "heading"): lambda v, r: [r],
    ("YamahaR50Nonlinear", "position"): lambda v, r: v,
    ("YamahaR50Nonlinear", "heading"): lambda v, r: [r],
    ("ReferenceFilter", "r"): lambda v, r: [v[1], v[0], v[2], r],     # [y x z ψ]
}
MOTIONS = ("hover", "straight", "turn")


class Trim(dict):
    """A trimmed operating point: ``{block: (xc, xd, u)}`` plus what certifies it.

    Attributes
    ----------
    motion : str
        ``hover``, ``straight`` or ``turn``.
    velocity : ndarray
        Earth-frame velocity [ẋ ẏ ż] of the drift states (ft/s for the R-50).
    yaw_rate : float
        Ω of the turning frame (``turn``), else 0.
    time : float
        Time at which sources were evaluated.
    residual : float
        Largest |equation| at the solution (≤ ``tol``).
    steady_residual : float
        Largest |J ż|: how fast the equations would drift along the motion.
    residuals : dict
        Largest residual per block.
    rates : dict
        ẋc of every block at the trim.
    signals : dict
        Every output port ``"block.port"`` at the trim.
    fixed, free : list of str
        What was held and what was solved for besides the states.
    solver : str
        IPOPT's return status.
    """

    _FIELDS = ("motion", "velocity", "yaw_rate", "time", "residual", "steady_residual", "residuals", "rates",
               "signals", "fixed", "free", "solver")

    def __init__(self, points=(), **fields):
        super().__init__(points)
        if set(fields) != set(self._FIELDS):
            raise TypeError(f"Trim needs every field at once: missing {sorted(set(self._FIELDS) - set(fields))}, "
                            f"unknown {sorted(set(fields) - set(self._FIELDS))}")
        for name, value in fields.items():      # given at construction, never patched afterwards
            setattr(self, name, value)

    def summary(self) -> dict:
        """A JSON-able account: motion, residuals, and per block the states that are not zero."""
        blocks = {}
        for name, (xc, xd, u) in self.items():
            if np.any(np.abs(xc) > 1e-12) or np.any(np.abs(xd) > 1e-12):
                blocks[name] = {"xc": xc.tolist(), "xd": xd.tolist()}
        return {"motion": self.motion, "velocity": self.velocity.tolist(), "yaw_rate": self.yaw_rate,
                "time": self.time, "residual": self.residual, "steady_residual": self.steady_residual,
                "solver": self.solver, "fixed": self.fixed, "free": self.free,
                "residuals": self.residuals, "states": blocks}


def _received_mode(b) -> int:
    """The mode a trim assumes for block ``b``: its channel's undisturbed mode (the channel says which)."""
    return mode_semantics(b)["nominal"]


def _order(d) -> list[str]:
    return [n for level in d.levels for names in level for n in names]


def _value(v, size: int, what: str, d) -> np.ndarray:
    try:
        a = np.broadcast_to(np.asarray(v, float), (size,)).astype(float)
    except (TypeError, ValueError):
        raise AnalysisError(f"trim: {what} needs {size} numbers, got {v!r}"[:300], file=d.source) from None
    if not np.all(np.isfinite(a)):
        raise AnalysisError(f"trim: {what} must be finite", file=d.source)
    return a


def _split_fix(d, fix: dict) -> tuple[dict, dict, dict]:
    """``fix`` keys 'block.name' → (states, inputs, outputs) to hold, each {(block, name): value}."""
    states, inputs, outputs = {}, {}, {}
    for key, v in (fix or {}).items():
        if not isinstance(key, str) or key.count(".") != 1 or key.split(".")[0] not in d.blocks:
            raise AnalysisError(f"trim: fix key {key!r} must read 'block.state' or 'block.port' of the diagram",
                                file=d.source)
        bn, n = key.split(".")
        b = d.blocks[bn]
        if n in b.continuous_states or n in b.discrete_states:
            st = b.continuous_states.get(n) or b.discrete_states[n]
            states[(bn, n)] = _value(v, st.size, f"fix {key!r}", d)
        elif n in b.inputs:
            inputs[(bn, n)] = _value(v, b.inputs[n].size, f"fix {key!r}", d)
        elif n in b.outputs:
            outputs[(bn, n)] = _value(v, b.outputs[n].size, f"fix {key!r}", d)
        else:
            raise AnalysisError(f"trim: block {bn!r} ({b.type_name}) has no state or port {n!r}", file=d.source,
                                block=bn, port=n)
    return states, inputs, outputs


def _cut_blocks(d, held: set) -> set[str]:
    """Blocks whose every output is held (fixed or free), and blocks that only feed those: not trimmed."""
    readers: dict[str, set[str]] = {n: set() for n in d.blocks}
    for (db, dp), (sb, sp) in d.connections.items():
        if (sb, sp) not in held:
            readers[sb].add(db)
    cut = {n for n, b in d.blocks.items() if b.outputs and all((n, p) in held for p in b.outputs)}
    changed = True
    while changed:
        changed = False
        for n, b in d.blocks.items():
            if n not in cut and b.outputs and readers[n] and readers[n] <= cut:
                cut.add(n)
                changed = True
    return cut


class _Symbolic:
    """The diagram as casadi symbols: unknown z → equations, every input and output."""

    def __init__(self, d, time, fixed_states, fixed_inputs, fixed_outputs, free, cut, rate_of):
        self.d = d
        self.z_parts, self.z0_parts, self.lo_parts, self.hi_parts, self.z_names = [], [], [], [], []
        self.xc, self.xd = {}, {}
        for n in d.blocks:
            b = d.blocks[n]
            self.xc[n] = self._states(b, b.continuous_states, b.initial_continuous, fixed_states, n in cut, True)
            self.xd[n] = self._states(b, b.discrete_states, b.initial_discrete, fixed_states, n in cut, False)
        sig = {f"{n}.{p}": ca.SX.zeros(port.size) for n, b in d.blocks.items() for p, port in b.outputs.items()}
        for ref in free:
            bn, pn = ref.split(".")
            s = ca.SX.sym(ref, d.blocks[bn].outputs[pn].size)
            self._unknown(s, np.zeros(s.numel()), f"{ref}")
            sig[ref] = s
        for (bn, pn), v in fixed_outputs.items():
            sig[f"{bn}.{pn}"] = ca.SX(ca.DM(v))
        self.u = {}
        for n in _order(d):
            b, cb = d.blocks[n], d.blocks[n].compiled()
            self.u[n] = self._inputs(b, sig, fixed_inputs)
            y = cb.out_fn(time, self.xc[n], self.xd[n], self.u[n], self.theta(b))
            for p, sl in cb.output_slices.items():
                ref = f"{n}.{p}"
                if ref not in free and (n, p) not in fixed_outputs:
                    sig[ref] = y[sl]
        for n in d.blocks:            # the inputs as read after the last pass
            self.u[n] = self._inputs(d.blocks[n], sig, fixed_inputs)
        eqs, self.eq_names = [], []
        for n, b in d.blocks.items():
            if n in cut:
                continue
            cb = b.compiled()
            th = self.theta(b)
            if b.n_cont:
                f = cb.deriv_fn(time, self.xc[n], self.xd[n], self.u[n], th)
                target = np.concatenate([np.asarray(rate_of(b, s), float).reshape(-1)
                                         for s in b.continuous_states])
                eqs.append(f - target)
                self.eq_names += [(n, s) for s, st in b.continuous_states.items() for _ in range(st.size)]
            if b.n_disc:
                eqs.append(cb.update_fn(time, self.xc[n], self.xd[n], self.u[n], th) - self.xd[n])
                self.eq_names += [(n, s) for s, st in b.discrete_states.items() for _ in range(st.size)]
        self.sig = sig
        self.g = ca.vertcat(*eqs) if eqs else ca.SX(0, 1)
        self.z = ca.vertcat(*self.z_parts) if self.z_parts else ca.SX(0, 1)
        self.z0 = np.concatenate(self.z0_parts) if self.z0_parts else np.zeros(0)
        self.lo = np.concatenate(self.lo_parts) if self.lo_parts else np.zeros(0)
        self.hi = np.concatenate(self.hi_parts) if self.hi_parts else np.zeros(0)

    def theta(self, b) -> float:
        if b.n_modes > 1:
            return float(_received_mode(b))
        if b.mode_of is not None:
            return float(_received_mode(self.d.blocks[b.mode_of]))
        return 0.0

    def _unknown(self, s, x0, name, lo=None, hi=None):
        self.z_parts.append(s)
        self.z0_parts.append(np.asarray(x0, float))
        self.lo_parts.append(np.full(s.numel(), -np.inf) if lo is None else lo)
        self.hi_parts.append(np.full(s.numel(), np.inf) if hi is None else hi)
        self.z_names += [name] * s.numel() if isinstance(name, str) else list(name)

    def _states(self, b, table, initial, fixed_states, is_cut, continuous):
        parts = []
        lo_b, hi_b = (b.validity_bounds() if continuous and hasattr(b, "validity_bounds")
                      else (np.full(len(initial), -np.inf), np.full(len(initial), np.inf)))
        for s, st in table.items():
            sl = slice(st.offset, st.offset + st.size)
            if (b.name, s) in fixed_states or is_cut:
                v = fixed_states.get((b.name, s), initial[sl])
                parts.append(ca.SX(ca.DM(v)))
                continue
            sym = ca.SX.sym(f"{b.name}.{s}", st.size)
            self._unknown(sym, initial[sl], [(b.name, s, i) for i in range(st.size)], lo_b[sl], hi_b[sl])
            parts.append(sym)
        return ca.vertcat(*parts) if parts else ca.SX(0, 1)

    def _inputs(self, b, sig, fixed_inputs):
        parts = []
        for p, port in b.inputs.items():
            if (b.name, p) in fixed_inputs:
                parts.append(ca.SX(ca.DM(fixed_inputs[(b.name, p)])))
                continue
            src = self.d.connections.get((b.name, p))
            parts.append(sig[f"{src[0]}.{src[1]}"] if src else ca.SX(ca.DM(np.full(port.size, port.default))))
        return ca.vertcat(*parts) if parts else ca.SX(0, 1)


def _solve(sym, z0, lo, hi, tol):
    nlp = {"x": sym.z, "f": 0.5 * ca.sumsqr(sym.z - z0), "g": sym.g}
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-14,
            "ipopt.constr_viol_tol": tol * 1e-3, "ipopt.max_iter": 500}
    solver = ca.nlpsol("trim", "ipopt", nlp, opts)
    n_g = sym.g.numel()
    res = solver(x0=np.clip(z0, lo, hi), lbx=lo, ubx=hi, lbg=np.zeros(n_g), ubg=np.zeros(n_g))
    return np.asarray(res["x"], float).reshape(-1), solver.stats().get("return_status", "?")


def _drift_rate(d, sym, rate_of) -> np.ndarray:
    """ż on the unknowns: each drift state moves at its prescribed rate, everything else is constant."""
    zdot = np.zeros(sym.z.numel())
    for k, name in enumerate(sym.z_names):
        if isinstance(name, tuple):
            n, s, i = name
            zdot[k] = np.asarray(rate_of(d.blocks[n], s), float).reshape(-1)[i]
    return zdot


def trim(diagram, motion: str = "hover", *, speed: float = 0.0, direction=(1.0, 0.0, 0.0), yaw_rate: float = 0.0,
         time: float = 0.0, fix: dict | None = None, free=(), tol: float = 1e-9) -> Trim:
    """Trim a diagram: an operating point at hover, in straight flight or in a coordinated turn.

    Parameters
    ----------
    diagram : Diagram
    motion : {"hover", "straight", "turn"}
        See the module docstring.
    speed : float
        Straight flight: speed V along ``direction`` (the unit of the positions per second).
    direction : sequence of 3 floats
        Straight flight: earth-frame direction [x y z] (normalized here).
    yaw_rate : float
        Turn: Ω (rad/s), read by every unconnected ``frame_rate`` input.
    time : float
        Time at which time sources (commands) are evaluated.
    fix : dict, optional
        ``{"block.state" | "block.port": value}`` held at the trim; a held output replaces the signal, and
        blocks whose every output is held (and blocks feeding only them) are left out of the equations.
    free : sequence of str
        Output signals ``"block.port"`` solved for (e.g. a command) instead of computed by their block.
    tol : float
        Largest residual accepted.

    Returns
    -------
    Trim
        ``{block: (xc, xd, u)}``, usable as ``linearize(d, op=trim)``.

    Raises
    ------
    AnalysisError
        If the motion is unknown, the diagram cannot turn, no trim is found, it lies outside a block's
        validity range, or the motion is not steady.
    """
    d = diagram.build()
    if motion not in MOTIONS:
        raise AnalysisError(f"trim: unknown motion {motion!r} (choose from {', '.join(MOTIONS)})", file=d.source)
    fs, fi, fo = _split_fix(d, fix)
    free = list(free)
    for ref in free:
        if not isinstance(ref, str) or ref.count(".") != 1 or ref.split(".")[0] not in d.blocks \
                or ref.split(".")[1] not in d.blocks[ref.split(".")[0]].outputs:
            raise AnalysisError(f"trim: free signal {ref!r} must name an output port 'block.port'", file=d.source)
    vel, omega = _motion(d, motion, speed, direction, yaw_rate, fi)
    for b in d.blocks.values():
        if isinstance(b, BlackBox):
            raise AnalysisError(f"trim: block {b.name!r} ({b.type_name}) is a black box without symbolic "
                                f"dynamics; it cannot be trimmed", file=d.source, block=b.name)

    def rate_of(b, s):
        f = _DRIFT.get((b.type_name, s))
        return f(vel, 0.0) if f else np.zeros(b.continuous_states[s].size)

    held = set(fo) | {tuple(r.split(".")) for r in free}
    cut = _cut_blocks(d, held)
    sym = _Symbolic(d, float(time), fs, fi, fo, free, cut, rate_of)
    z, r, status = _solve_certified(d, sym, tol, motion)
    steady = _check_steady(d, sym, z, _drift_rate(d, sym, rate_of), motion, vel)
    return _result(d, sym, z, r, steady, status, motion, vel, omega, time, fix, free)


def _motion(d, motion, speed, direction, yaw_rate, fi) -> tuple[np.ndarray, float]:
    """Velocity of the drift states and Ω of the turning frame; a turn holds every free ``frame_rate`` at Ω."""
    vel = np.zeros(3)
    if motion == "straight":
        dvec = _value(direction, 3, "direction", d)
        if not np.linalg.norm(dvec) > 0:
            raise AnalysisError("trim: direction must not be zero", file=d.source)
        vel = float(speed) * dvec / np.linalg.norm(dvec)
    omega = 0.0
    if motion == "turn":
        omega = float(yaw_rate)
        turning = [(n, "frame_rate") for n, b in d.blocks.items() if "frame_rate" in b.inputs
                   and (n, "frame_rate") not in d.connections]
        if not turning:
            raise AnalysisError("trim: a turn needs vehicles with a turning frame (an unconnected 'frame_rate' "
                                "input, e.g. --set vehicle.type=YamahaR50Nonlinear)", file=d.source)
        for key in turning:
            fi.setdefault(key, np.array([omega]))
    return vel, omega


def _solve_certified(d, sym, tol, motion):
    """Solve without bounds; outside a validity range, again with them; refuse what does not reach ``tol``."""
    inf = np.full(sym.z.numel(), np.inf)
    z, status = _solve(sym, sym.z0, -inf, inf, tol)
    gfun = ca.Function("g", [sym.z], [sym.g])
    r = np.abs(np.asarray(gfun(z), float).reshape(-1))
    bad = np.flatnonzero((z < sym.lo - 1e-12) | (z > sym.hi + 1e-12))
    if r.size and r.max() <= tol and bad.size:
        z_b, status_b = _solve(sym, sym.z0, sym.lo, sym.hi, tol)
        r_b = np.abs(np.asarray(gfun(z_b), float).reshape(-1))
        if r_b.size and r_b.max() <= tol:
            z, r, status, bad = z_b, r_b, status_b, np.zeros(0, int)
        else:
            _refuse_range(d, sym, z, bad, motion)
    if r.size and not r.max() <= tol:
        k = int(np.nanargmax(r))
        n, s = sym.eq_names[k]
        raise AnalysisError(f"trim: no {motion} trim found (IPOPT: {status}); largest residual {r[k]:.3g} in the "
                            f"equation of state {s!r} of block {n!r} ({d.blocks[n].type_name}), tolerance {tol:g}",
                            file=d.source, block=n)
    return z, r, status


def _check_steady(d, sym, z, zdot, motion, vel) -> np.ndarray:
    """|J ż|: the equations must stay satisfied as the drift states move (a steady motion), else refuse."""
    steady = np.abs(np.asarray(ca.Function("jv", [sym.z], [ca.jtimes(sym.g, sym.z, ca.DM(zdot))])(z),
                               float).reshape(-1)) if sym.g.numel() else np.zeros(0)
    if steady.size and steady.max() > 1e-7 * max(1.0, np.abs(zdot).max()):
        k = int(np.argmax(steady))
        n, s = sym.eq_names[k]
        raise AnalysisError(f"trim: a {motion} motion at {np.linalg.norm(vel):g}/s is not steady: the equation of "
                            f"state {s!r} of block {n!r} ({d.blocks[n].type_name}) drifts at {steady[k]:.3g} per "
                            f"second along it (the block reads an absolute position; for a ReferenceFilter set "
                            f"pole = 0)", file=d.source, block=n)
    return steady


def _refuse_range(d, sym, z, bad, motion):
    k = int(bad[0])
    n, s, i = sym.z_names[k]
    b = d.blocks[n]
    raise AnalysisError(f"trim: no {motion} trim within the validity range of block {n!r} ({b.type_name}): the "
                        f"trim needs {s}[{i}] = {z[k]:.4g}, outside [{sym.lo[k]:.4g}, {sym.hi[k]:.4g}] "
                        f"(max_tilt / max_speed of the hover-identified model)", file=d.source, block=n)


def _result(d, sym, z, r, steady, status, motion, vel, omega, time, fix, free) -> Trim:
    outs = ca.Function("num", [sym.z], [ca.vertcat(*(ca.vertcat(sym.xc[n], sym.xd[n], sym.u[n])
                                                     for n in d.blocks))])
    flat = np.asarray(outs(z), float).reshape(-1)
    points = {}
    k = 0
    rates = {}
    for n, b in d.blocks.items():
        nu = sum(p.size for p in b.inputs.values())
        xc, xd, u = flat[k:k + b.n_cont], flat[k + b.n_cont:k + b.n_cont + b.n_disc], \
            flat[k + b.n_cont + b.n_disc:k + b.n_cont + b.n_disc + nu]
        k += b.n_cont + b.n_disc + nu
        points[n] = (xc, xd, u)
        if b.n_cont:
            th = sym.theta(b)
            rates[n] = np.asarray(b.compiled().deriv_fn(float(time), xc, xd, u, th), float).reshape(-1)
    sf = ca.Function("sig", [sym.z], [ca.vertcat(*sym.sig.values())])
    sv = np.asarray(sf(z), float).reshape(-1)
    sig, k = {}, 0
    for ref, e in sym.sig.items():
        sig[ref] = sv[k:k + e.numel()]
        k += e.numel()
    per_block: dict[str, float] = {}
    for (n, _s), v in zip(sym.eq_names, r):
        per_block[n] = max(per_block.get(n, 0.0), float(v))
    return Trim(points, motion=motion, velocity=vel, yaw_rate=omega, time=float(time),
                residual=float(r.max()) if r.size else 0.0,
                steady_residual=float(steady.max()) if steady.size else 0.0,
                residuals=per_block, rates=rates, signals=sig, fixed=sorted(fix or {}), free=list(free),
                solver=status)
