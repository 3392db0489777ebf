"""The Yamaha R-50 as a rigid body: Eqs 6.1–6.2 without the hover assumption.

:class:`~meshflight.components.uav.YamahaR50` is the thesis' hover model: it
integrates the body velocities u, v, w and the yaw rate r straight into the
earth-frame position and heading and writes gravity as −gθ, gφ (§6.2).
:class:`YamahaR50Nonlinear` keeps every identified rotor/flapping and
stability-derivative term of Eq 6.1 as it is and replaces the kinematics and
gravity by those of a rigid body (NED axes, Euler angles in the order ψ, θ, φ;
the standard flat-earth equations, e.g. Stevens & Lewis, *Aircraft Control and
Simulation*, ch. 1):

* translational equations in body axes with the Coriolis terms and gravity
  through the full rotation,
  u̇ = X_u u − g a − g sin θ + r v − q w,
  v̇ = Y_v v + g b + g sin φ cos θ + p w − r u,
  ẇ = (row w of Eq 6.1) + g (cos φ cos θ − 1) + q u − p v
  (the −g is the hover thrust that the identified Z-row is a deviation from);
* Euler-angle rates from the body rates,
  φ̇ = p + tan θ (q sin φ + r cos φ), θ̇ = q cos φ − r sin φ,
  ψ̇ = (q sin φ + r cos φ)/cos θ;
* position from the body velocity through the rotation matrix R(φ, θ, ψ).

The rotational rows (ṗ, q̇ with L, M derivatives), the flapping rows (ȧ, ḃ),
the yaw rows (ṙ, ṙ_fb) and every input column are those of Eq 6.1 unchanged:
the thesis gives no inertias, so no gyroscopic terms (I_yy − I_zz) q r are
added — they are part of what Shim's identification absorbed.  At hover the
casadi linearization of this block equals ``YamahaR50``'s matrices (a test).

**Turning frame.**  The optional input ``frame_rate`` Ω (rad/s, default 0)
expresses the position and heading in a frame that coincides with the earth
frame at t = 0 and rotates at Ω(t) about the vertical through
``frame_center`` (x_c, y_c): with χ̇ = Ω, p_e − c = R_z(χ)(p_f − c) and
ψ_f = ψ − χ,

  ṗ_f = R(φ, θ, ψ_f) [u v w]ᵀ − Ω ẑ × (p_f − c),   ψ̇_f = ψ̇ − Ω,

which no longer depends on χ: a formation turning steadily at Ω is an
equilibrium of this model, so its linearization is constant in time (the
rotating-frame formulation of issue 16).  Ω = 0 is the earth frame.  The
``measurement`` rates are the pose rates in that frame, as the derivative
terms of Shim's K(s) = K_p + s K_d need.

Validity range: :meth:`validity_bounds` (tilt |φ|, |θ| ≤ ``max_tilt``, body
speeds |u|, |v|, |w| ≤ ``max_speed``) is where the trim accepts a solution —
the identified derivatives are a hover model.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.errors import ParameterError

from .base import Block, Parameter, dm, register
from .stepping import SelfStepping, SteppedGroup
from .uav import DELTA_UNIT, G_FT, MEASUREMENT_UNIT, POSE_UNIT, declare_r50_states, r50_matrices

#: state layout, the same as YamahaR50's x̄ = [u v p q φ θ a b w r r_fb x y z ψ]
U, V, P, Q, PHI, THETA, A_FLAP, B_FLAP, W, R, R_FB, X, Y, Z, PSI = range(15)


def identified_matrices(g: float = G_FT) -> tuple[np.ndarray, np.ndarray]:
    """A₁, B₁ of Eq 6.1 without the hover kinematics and gravity that the rigid body replaces.

    Zeroes the −gθ of u̇, the gφ of v̇ and the rows φ̇ = p, θ̇ = q; keeps the
    flapping terms −g a, g b (the tilt of the hover thrust) and every
    identified derivative.
    """
    A1, B1 = r50_matrices(g)
    A = A1.copy()
    A[U, THETA] = 0.0
    A[V, PHI] = 0.0
    A[PHI, :] = 0.0
    A[THETA, :] = 0.0
    return A, B1


def rotation(phi, theta, psi):
    """R(φ, θ, ψ): body to NED axes, Euler order ψ (yaw), θ (pitch), φ (roll); casadi symbols or numbers."""
    cf, sf, ct, st, cp, sp = ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta), ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
        ca.horzcat(ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
        ca.horzcat(-st, sf * ct, cf * ct))


@register
class YamahaR50Nonlinear(Block, SelfStepping):
    """Rigid-body Yamaha R-50 with the identified terms of Eqs 6.1–6.2 (issue 16).

    Same state layout, ports, units and parameters as
    :class:`~meshflight.components.uav.YamahaR50`, so a topology swaps one for
    the other (``--set vehicle.type=YamahaR50Nonlinear``); in addition an
    optional input ``frame_rate`` Ω and the parameters ``frame_center``,
    ``max_tilt`` and ``max_speed`` (see the module docstring).

    Outputs (the ``measurement`` reads ``frame_rate`` directly, nothing else
    feeds through): ``position`` [x y z] (ft, in the turning frame), ``velocity``
    [u v w] (body axes, ft/s), ``attitude`` [φ θ], ``heading`` ψ (turning
    frame), ``angular_rate`` [p q r], ``flapping`` [a b], ``pose`` [y x z ψ] and
    ``measurement`` [y x z ψ ẏ ẋ ż ψ̇] with the rates of the pose.
    """

    parameters = (
        Parameter("g", G_FT, "ft/s2", doc="gravitational constant g of Eq 6.1"),
        Parameter("x0", 0.0, "ft", doc="initial x (earth frame)", initial=True),
        Parameter("y0", 0.0, "ft", doc="initial y", initial=True),
        Parameter("z0", 0.0, "ft", doc="initial z", initial=True),
        Parameter("psi0", 0.0, "rad", doc="initial heading ψ", initial=True),
        Parameter("frame_center", [0.0, 0.0], "ft", kind="vector",
                  doc="(x_c, y_c): vertical axis the frame of 'frame_rate' turns about"),
        Parameter("max_tilt", 0.5, "rad", doc="validity range: largest roll and pitch at a trim"),
        Parameter("max_speed", 30.0, "ft/s", doc="validity range: largest body velocity component at a trim"),
        Parameter("integrator", "cvodes", kind="str",
                  doc="'cvodes' (the master's, tolerances 1e-10) or 'rk4' (batched fixed-step RK4, substeps ≤ 5 ms)"),
    )

    def setup(self):
        p = self.params
        if p["frame_center"].shape != (2,):
            raise ParameterError(f"parameter 'frame_center' of block {self.name!r} (YamahaR50Nonlinear) must be "
                                 f"two numbers [x_c, y_c], got {p['frame_center'].tolist()}", block=self.name,
                                 where=("params", "frame_center"))
        if p["integrator"] not in ("cvodes", "rk4"):
            raise ParameterError(f"parameter 'integrator' of block {self.name!r} (YamahaR50Nonlinear) must be "
                                 f"'cvodes' or 'rk4', got {p['integrator']!r}", block=self.name,
                                 where=("params", "integrator"))
        for k in ("max_tilt", "max_speed"):
            if not p[k] > 0:
                raise ParameterError(f"parameter {k!r} of block {self.name!r} (YamahaR50Nonlinear) must be > 0, "
                                     f"got {p[k]}", block=self.name, where=("params", k))
        self.A_id, self.B_id = identified_matrices(p["g"])
        self.declare_input("delta", 4, DELTA_UNIT)
        self.declare_input("disturbance", 4, DELTA_UNIT, optional=True)
        self.declare_input("frame_rate", 1, "rad/s", optional=True)
        declare_r50_states(self, p)
        for name, size, unit in (("position", 3, "ft"), ("velocity", 3, "ft/s"), ("attitude", 2, "rad"),
                                 ("heading", 1, "rad"), ("angular_rate", 3, "rad/s"), ("flapping", 2, "rad"),
                                 ("pose", 4, POSE_UNIT)):
            self.declare_output(name, size, unit, feedthrough=())
        self.declare_output("measurement", 8, MEASUREMENT_UNIT, feedthrough=("frame_rate",))

    def _kinematics(self, xc, omega):
        """Pose rates [ẋ ẏ ż ψ̇] in the turning frame (Euler kinematics, R(φ, θ, ψ_f) and −Ω ẑ × (p − c))."""
        phi, theta, psi = xc[PHI], xc[THETA], xc[PSI]
        q, r = xc[Q], xc[R]
        c = self.params["frame_center"]
        vel = rotation(phi, theta, psi) @ ca.vertcat(xc[U], xc[V], xc[W])
        # ẑ × (p − c) = (−(y − y_c), x − x_c, 0) in NED axes
        dx = vel[0] + omega * (xc[Y] - c[1])
        dy = vel[1] - omega * (xc[X] - c[0])
        dpsi = (q * ca.sin(phi) + r * ca.cos(phi)) / ca.cos(theta) - omega
        return ca.vertcat(dx, dy, vel[2], dpsi)

    def derivatives(self, t, xc, xd, u, theta):
        g = self.params["g"]
        lin = dm(self.A_id) @ xc[:11] + dm(self.B_id) @ (u["delta"] + u["disturbance"])
        uu, vv, pp, qq, phi, th, ww, rr = xc[U], xc[V], xc[P], xc[Q], xc[PHI], xc[THETA], xc[W], xc[R]
        du = lin[U] - g * ca.sin(th) + rr * vv - qq * ww
        dv = lin[V] + g * ca.sin(phi) * ca.cos(th) + pp * ww - rr * uu
        dw = lin[W] + g * (ca.cos(phi) * ca.cos(th) - 1.0) + qq * uu - pp * vv
        dphi = pp + ca.tan(th) * (qq * ca.sin(phi) + rr * ca.cos(phi))
        dth = qq * ca.cos(phi) - rr * ca.sin(phi)
        kin = self._kinematics(xc, u["frame_rate"])
        return ca.vertcat(du, dv, lin[P], lin[Q], dphi, dth, lin[A_FLAP], lin[B_FLAP], dw, lin[R], lin[R_FB],
                          kin)

    def output(self, t, xc, xd, u, theta):
        kin = self._kinematics(xc, u["frame_rate"])
        pose = ca.vertcat(xc[Y], xc[X], xc[Z], xc[PSI])
        rate = ca.vertcat(kin[1], kin[0], kin[2], kin[3])
        return {"position": xc[X:Z + 1], "velocity": ca.vertcat(xc[U], xc[V], xc[W]), "attitude": xc[PHI:THETA + 1],
                "heading": xc[PSI], "angular_rate": ca.vertcat(xc[P], xc[Q], xc[R]), "flapping": xc[A_FLAP:B_FLAP + 1],
                "pose": pose, "measurement": ca.vertcat(pose, rate)}

    def steps_itself(self) -> bool:
        """True with ``integrator = "rk4"`` (the batched :class:`RK4Group`); with ``cvodes`` the master integrates."""
        return self.params["integrator"] == "rk4"

    def stepped_group(self, blocks, h: float, in_idx: np.ndarray, out_idx: np.ndarray) -> "RK4Group":
        """The batched RK4 that steps these blocks (asked only when :meth:`steps_itself`).

        Parameters
        ----------
        blocks : list of YamahaR50Nonlinear
            The batch (equal signature, hence equal parameters).
        h : float
            Communication step (s).
        in_idx, out_idx : ndarray
            Positions of each block's inputs and outputs in the master's signal vector.

        Returns
        -------
        RK4Group
        """
        return RK4Group(blocks, h, in_idx, out_idx)

    def validity_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the continuous state inside which the hover-identified model is trusted."""
        lo, hi = np.full(15, -np.inf), np.full(15, np.inf)
        for i in (PHI, THETA):
            lo[i], hi[i] = -self.params["max_tilt"], self.params["max_tilt"]
        for i in (U, V, W):
            lo[i], hi[i] = -self.params["max_speed"], self.params["max_speed"]
        return lo, hi


def earth_state(xf: np.ndarray, chi: float, center) -> np.ndarray:
    """Map a turning-frame state (frame angle χ) to earth axes: p_e = c + R_z(χ)(p_f − c), ψ_e = ψ_f + χ."""
    x = np.array(xf, float).copy()
    c = np.asarray(center, float)
    cz, sz = np.cos(chi), np.sin(chi)
    d = x[X:Y + 1] - c
    x[X:Y + 1] = c + np.array([cz * d[0] - sz * d[1], sz * d[0] + cz * d[1]])
    x[PSI] = x[PSI] + chi
    return x


class RK4Group(SteppedGroup):
    """Identical YamahaR50Nonlinear blocks stepped by one batched, fixed-step classical RK4 (casadi ``map``).

    ceil(h / 5 ms) substeps per communication step with the inputs held (the master's zero-order hold);
    relative error per 100 ms step about 3e-8 against CVODES at 1e-10 on the formation's states (measured
    in benchmarks/bench_nonlinear_uav.py).  Used when ``integrator = "rk4"``.
    """

    MAX_SUBSTEP = 0.005

    def __init__(self, blocks, h: float, in_idx: np.ndarray, out_idx: np.ndarray):
        self.in_idx, self.out_idx, self.nb = in_idx, out_idx, len(blocks)
        cb = blocks[0].compiled()
        self.cb = cb
        self.Xc = np.array([b.initial_continuous for b in blocks], float).T          # (n_cont, nb)
        n = max(1, int(np.ceil(h / self.MAX_SUBSTEP - 1e-9)))
        dt = h / n
        x, u, t0 = ca.SX.sym("x", cb.n_cont), ca.SX.sym("u", cb.n_u), ca.SX.sym("t0")
        xd, th = ca.SX(0, 1), ca.SX(0)

        def f(xx, tt):
            return cb.deriv_fn(tt, xx, xd, u, th)
        xk = x
        for i in range(n):
            t = t0 + i * dt
            k1 = f(xk, t)
            k2 = f(xk + dt / 2 * k1, t + dt / 2)
            k3 = f(xk + dt / 2 * k2, t + dt / 2)
            k4 = f(xk + dt * k3, t + dt)
            xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.step = ca.Function("r50_rk4", [x, u, t0], [xk]).expand().map(self.nb)
        self.out = cb.out_fn.map(self.nb)
        self._nod, self._th = np.zeros((0, self.nb)), np.zeros((1, self.nb))

    def outputs(self, t: float, sig: np.ndarray, theta) -> None:
        """The outputs at t from the block's casadi output function, mapped over the batch."""
        U = sig[self.in_idx].T
        Y = np.asarray(self.out(t, self.Xc, self._nod, U, self._th))
        sig[self.out_idx] = Y.reshape(self.cb.n_y, self.nb).T

    def advance(self, t: float, sig: np.ndarray, theta) -> None:
        """ceil(h / 5 ms) RK4 substeps with the inputs of t held."""
        self.Xc = np.asarray(self.step(self.Xc, sig[self.in_idx].T, t)).reshape(self.cb.n_cont, self.nb)
