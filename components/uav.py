"""Blocks of the thesis' Chapter 6: the Yamaha R-50 hover model and D. Shim's controller.

Units follow the thesis: feet, radians and seconds.  The formation signals
are the thesis' p_ij = [y x z ψ] (the outputs controlled by the outer loop,
Fig 6.2) and, "in a slight abuse of notation" (§6.4), the 8-vector
[p_ij; ṗ_ij] = [y x z ψ v u w r] that a vehicle senses of its neighbours
and that the leader broadcasts.  Their units are declared per component,
e.g. ``"ft,ft,ft,rad"``.

* :class:`YamahaR50` — the 15-state hover model of Eqs 6.1–6.2.
* :class:`ShimController` — the inner attitude loop and PD outer loop of
  Eqs 6.3–6.4 (and the λ split of Eq 6.6), a static gain sampled at the
  communication step and zero-order held.
* :class:`MeshSpacingError` — ε^R, ε^C and their average e_ij (Eq 3.1, §3.3),
  with the rates from the measured velocities.
* :class:`ReferenceFilter` — F_c(s) = 1/(s + a) per channel (Fig 6.8): the
  leader's reference r and ṙ from a velocity command.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.errors import ParameterError

from .base import Block, Parameter, register, dm

#: gravitational constant of Eq 6.1 (ft/s²)
G_FT = 32.2

#: units of the outer-loop output p = [y x z ψ] and of its rate
POSE_UNIT = "ft,ft,ft,rad"
POSE_RATE_UNIT = "ft/s,ft/s,ft/s,rad/s"
#: units of the sensed / broadcast 8-vector [p; ṗ]
MEASUREMENT_UNIT = POSE_UNIT + "," + POSE_RATE_UNIT
#: the four inputs [δ_lat δ_lon δ_col δ_ped] (the thesis gives no unit)
DELTA_UNIT = "1"


def r50_matrices(g: float = G_FT) -> tuple[np.ndarray, np.ndarray]:
    """A₁ (11×11) and B₁ (11×4) of Eq 6.1, with the errata of thesis-targets.md.

    State x₁ = [u v p q φ θ a b w r r_fb], input ū = [δ_lat δ_lon δ_col δ_ped].
    Two rows differ from the seed's text extraction, which came out damaged:

    * A₁ row 2 (v̇) is ``0 −0.425 0 0 g 0 0 g 0 0 0`` (gravity acts through the
      roll φ and the lateral flapping b, like u̇ = X_u u − g θ − g a), not the
      printed ``0 −0.425 0 0 0 g 0 0 g 0 0``;
    * B₁ has 11 rows (printed with 10): rows u…θ are zero, then
      a: [−0.842 2.823 0 0], b: [−2.409 −0.351 0 0], w: [0 0 70.504 0],
      r: [0 0 23.626 44.873], r_fb: [0 0 0 0].
    """
    A1 = np.array([
        [-0.126, 0, 0, 0, 0, -g, -g, 0, 0, 0, 0],
        [0, -0.425, 0, 0, g, 0, 0, g, 0, 0, 0],
        [-0.168, 0.087, 0, 0, 0, 0, 36.705, 161.109, 0, 0, 0],
        [-0.082, -0.052, 0, 0, 0, 0, 63.576, -19.493, 0, 0, 0],
        [0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, -1, 0, 0, -3.444, 0.829, 0, 0, 0],
        [0, 0, -1, 0, 0, 0, 0.361, -3.444, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, -38.995, 9.640, -0.760, 8.423, 0],
        [0, 0, -1.33, 0, 0, 0, 0, 0, 0.057, -5.511, -44.873],
        [0, 0, 0, 0, 0, 0, 0, 0, 0, 1.816, -11.021]], float)
    B1 = np.zeros((11, 4))
    B1[6] = [-0.842, 2.823, 0, 0]
    B1[7] = [-2.409, -0.351, 0, 0]
    B1[8] = [0, 0, 70.504, 0]
    B1[9] = [0, 0, 23.626, 44.873]
    return A1, B1


def r50_augmented(g: float = G_FT) -> tuple[np.ndarray, np.ndarray]:
    """A (15×15) and B (15×4) of Eq 6.2: x̄ = [x₁; x y z ψ], positions and heading integrated."""
    A1, B1 = r50_matrices(g)
    A = np.zeros((15, 15))
    A[:11, :11] = A1
    A[11, 0] = A[12, 1] = A[13, 8] = A[14, 9] = 1.0   # ẋ = u, ẏ = v, ż = w, ψ̇ = r
    B = np.vstack([B1, np.zeros((4, 4))])
    return A, B


#: rows of x̄ read by p = [y x z ψ] (C of Fig 6.2) and by ṗ = [v u w r]
POSE_ROWS = (12, 11, 13, 14)
POSE_RATE_ROWS = (1, 0, 8, 9)



def declare_r50_states(block, p) -> None:
    """The R-50's continuous states, in one order for the hover and the rigid-body model (same layout)."""
    block.declare_continuous_state("body_velocity", 2, 0.0, "ft/s")    # u v
    block.declare_continuous_state("body_rate", 2, 0.0, "rad/s")       # p q
    block.declare_continuous_state("attitude", 2, 0.0, "rad")          # φ θ
    block.declare_continuous_state("flapping", 2, 0.0, "rad")          # a b
    block.declare_continuous_state("heave_velocity", 1, 0.0, "ft/s")   # w
    block.declare_continuous_state("yaw_rate", 1, 0.0, "rad/s")        # r
    block.declare_continuous_state("yaw_feedback", 1, 0.0, "rad/s")    # r_fb
    block.declare_continuous_state("position", 3, [p["x0"], p["y0"], p["z0"]], "ft")
    block.declare_continuous_state("heading", 1, p["psi0"], "rad")

@register
class YamahaR50(Block):
    """Linear hover model of a Yamaha R-50 helicopter, Eqs 6.1–6.2 (Shim [87]).

    ẋ̄ = A x̄ + B ū with x̄ = [u v p q φ θ a b w r r_fb x y z ψ] and
    ū = [δ_lat δ_lon δ_col δ_ped]; the positions and heading integrate
    u, v, w, r (the hover assumption of §6.2: no frame rotation).

    A₁ row 2 and the 11-row B₁ are the corrected ones of
    ``shared/reference/thesis-targets.md`` (errata), see :func:`r50_matrices`;
    with them T_o reproduces Fig 6.5 (σ̄ 2.27, ρ 1.77).

    Outputs (no direct feedthrough): ``position`` [x y z] (ft), ``velocity``
    [u v w] (ft/s), ``attitude`` [φ θ] (rad), ``heading`` ψ (rad),
    ``angular_rate`` [p q r] (rad/s), ``flapping`` [a b] (rad), ``pose``
    p = [y x z ψ] (the outer-loop output C x̄ of Fig 6.2) and
    ``measurement`` [p; ṗ] = [y x z ψ v u w r] (§6.4).
    """

    parameters = (
        Parameter("g", G_FT, "ft/s2", doc="gravitational constant g of Eq 6.1"),
        Parameter("x0", 0.0, "ft", doc="initial x (earth frame)", initial=True),
        Parameter("y0", 0.0, "ft", doc="initial y", initial=True),
        Parameter("z0", 0.0, "ft", doc="initial z", initial=True),
        Parameter("psi0", 0.0, "rad", doc="initial heading ψ", initial=True),
    )

    def setup(self):
        p = self.params
        self.A, self.B = r50_augmented(p["g"])
        self.declare_input("delta", 4, DELTA_UNIT)
        self.declare_input("disturbance", 4, DELTA_UNIT, optional=True)
        declare_r50_states(self, p)
        for name, size, unit in (("position", 3, "ft"), ("velocity", 3, "ft/s"), ("attitude", 2, "rad"),
                                 ("heading", 1, "rad"), ("angular_rate", 3, "rad/s"), ("flapping", 2, "rad"),
                                 ("pose", 4, POSE_UNIT), ("measurement", 8, MEASUREMENT_UNIT)):
            self.declare_output(name, size, unit, feedthrough=())

    def derivatives(self, t, xc, xd, u, theta):
        return dm(self.A) @ xc + dm(self.B) @ (u["delta"] + u["disturbance"])

    def output(self, t, xc, xd, u, theta):
        pose = ca.vertcat(*[xc[i] for i in POSE_ROWS])
        rate = ca.vertcat(*[xc[i] for i in POSE_RATE_ROWS])
        return {"position": xc[11:14], "velocity": ca.vertcat(xc[0], xc[1], xc[8]), "attitude": xc[4:6],
                "heading": xc[14], "angular_rate": ca.vertcat(xc[2], xc[3], xc[9]), "flapping": xc[6:8],
                "pose": pose, "measurement": ca.vertcat(pose, rate)}


#: Shim's gains of Eq 6.3
SHIM_GAINS = {"K_phi": -0.55, "K_v": -0.02, "K_y": -0.01, "K_theta": 0.55, "K_u": -0.02, "K_x": -0.01,
              "K_w": 0.035, "K_z": 0.12, "K_psi": 1.0}


def shim_gains(params: dict | None = None) -> dict[str, np.ndarray]:
    """The matrices of Eqs 6.3–6.4 from the nine gains.

    Returns ``K_a`` (4×2, inner loop on [φ θ]), ``K_p`` = diag(K_y, K_x, K_z, K_ψ)
    and ``K_d`` = diag(K_v, K_u, K_w, 0), so that K(s) = K_p + s K_d (Eq 6.4)
    and ū = −K_a [φ; θ] + K_p e + K_d ė.
    """
    g = dict(SHIM_GAINS, **(params or {}))
    Ka = np.array([[g["K_phi"], 0.0], [0.0, g["K_theta"]], [0.0, 0.0], [0.0, 0.0]])
    Kp = np.diag([g["K_y"], g["K_x"], g["K_z"], g["K_psi"]])
    Kd = np.diag([g["K_v"], g["K_u"], g["K_w"], 0.0])
    return {"K_a": Ka, "K_p": Kp, "K_d": Kd}


@register
class ShimController(Block):
    """D. Shim's hover controller, Eqs 6.3–6.4, sampled and zero-order held.

    ū = −K_a [φ; θ] + K_p ê + K_d ê̇ with K(s) = diag(K_v s + K_y, K_u s + K_x,
    K_w s + K_z, K_ψ) = K_p + s K_d; the derivative terms are realised by
    feeding back measured velocities (``error_rate``), so the controller is a
    static gain.  It is a *sampled* block: the master evaluates it at each
    communication step t_k and holds ū over the step (100 ms in the thesis).

    The error ê is

    * ``lam = 1`` (default): ê = e, the predecessor (or reference) error —
      Eq 6.5, or Eq 6.4 for the leader;
    * ``leader = true``: ê = λ e + (1 − λ) e_l with e_l the error to the
      leader's broadcast position (Eq 6.6: K_p = λK, K_l = (1 − λ)K);
    * ``fallback = true`` as well: an input ``received`` (θ of a ``flag``
      channel) switches to predecessor-only control with the full gain K
      when the leader packet is lost, ê = e + θ (1 − λ)(e_l − e).
    """

    sampled = True
    parameters = tuple(Parameter(k, v, doc=f"gain {k} of Eq 6.3 (Shim)") for k, v in SHIM_GAINS.items()) + (
        Parameter("lam", 1.0, doc="λ of Eq 6.6: weight of the predecessor error (1: predecessor only)"),
        Parameter("leader", False, kind="bool", doc="read the leader error inputs (Eq 6.6)"),
        Parameter("fallback", False, kind="bool",
                  doc="read 'received' and fall back to predecessor-only control with gain K when 0"),
    )

    def setup(self):
        p = self.params
        if not 0.0 <= p["lam"] <= 1.0:
            raise ParameterError(f"parameter 'lam' of block {self.name!r} (ShimController) must lie in [0, 1], "
                                 f"got {p['lam']}", block=self.name, where=("params", "lam"))
        if p["fallback"] and not p["leader"]:
            raise ParameterError(f"block {self.name!r} (ShimController): fallback needs leader = true",
                                 block=self.name)
        self.declare_input("error", 4, POSE_UNIT)
        self.declare_input("error_rate", 4, POSE_RATE_UNIT)
        self.declare_input("attitude", 2, "rad")
        if p["leader"]:
            self.declare_input("leader_error", 4, POSE_UNIT)
            self.declare_input("leader_error_rate", 4, POSE_RATE_UNIT)
        if p["fallback"]:
            self.declare_input("received", 1, "1")
        self.declare_output("delta", 4, DELTA_UNIT)

    @property
    def gains(self) -> dict[str, np.ndarray]:
        """The matrices K_a, K_p, K_d of Eqs 6.3–6.4 at this block's gains (:func:`shim_gains`)."""
        return shim_gains({k: float(self.params[k]) for k in SHIM_GAINS})

    def output(self, t, xc, xd, u, theta):
        p = self.params
        k = _gain_matrices({n: p[n] for n in SHIM_GAINS})
        e, de = u["error"], u["error_rate"]
        if p["leader"]:
            w = (1.0 - p["lam"]) * (u["received"] if p["fallback"] else 1.0)
            e = e + w * (u["leader_error"] - e)
            de = de + w * (u["leader_error_rate"] - de)
        delta = -k["K_a"] @ u["attitude"] + k["K_p"] @ e + k["K_d"] @ de
        return {"delta": delta}


def _gain_matrices(gains: dict) -> dict:
    """:func:`shim_gains` as casadi matrices when some gain is a symbol (a data parameter), else as DM.

    The matrices are dense with the same entries either way (a zero of
    Eqs 6.3–6.4 a constant 0), so casadi builds the same products and every
    number is the same as with the gains as constants.
    """
    if all(isinstance(v, float) for v in gains.values()):
        return {n: dm(M) for n, M in shim_gains(gains).items()}
    g = dict(SHIM_GAINS, **gains)
    z = ca.SX(0.0)

    def sx(rows):
        return ca.vertcat(*[ca.horzcat(*[ca.SX(v) if isinstance(v, float) else v for v in r]) for r in rows])
    return {"K_a": sx([[g["K_phi"], z], [z, g["K_theta"]], [z, z], [z, z]]),
            "K_p": sx([[g["K_y"], z, z, z], [z, g["K_x"], z, z], [z, z, g["K_z"], z], [z, z, z, g["K_psi"]]]),
            "K_d": sx([[g["K_v"], z, z, z], [z, g["K_u"], z, z], [z, z, g["K_w"], z], [z, z, z, z]])}


@register
class MeshSpacingError(Block):
    """Spacing error of a mesh vehicle and its rate, Eq 3.1 and §3.3.

    With the sensed 8-vectors m = [p; ṗ] of the vehicles ahead (``ahead1`` …
    ``aheadK``) and of the vehicle itself (``own``):
    ε_k = p_k − p_own − δ_k, e = (1/K) Σ ε_k (the averaged e_ij of §3.3 for
    K = 2), and ė = (1/K) Σ (ṗ_k − ṗ_own) from the measured velocities.
    ``spacing`` holds one desired spacing δ_k (4-vector, [y x z ψ]) per row.
    """

    parameters = (Parameter("spacing", [[0.0, 0.0, 0.0, 0.0]], "ft", kind="matrix",
                            doc="desired spacings δ_k, one 4-vector [y x z ψ] per vehicle ahead"),)

    def setup(self):
        S = self.params["spacing"]
        if S.shape[1] != 4 or S.shape[0] < 1:
            raise ParameterError(f"parameter 'spacing' of block {self.name!r} (MeshSpacingError) must have rows "
                                 f"of 4 numbers [y x z psi], got shape {S.shape}", block=self.name,
                                 where=("params", "spacing"))
        for k in range(S.shape[0]):
            self.declare_input(f"ahead{k + 1}", 8, MEASUREMENT_UNIT)
        self.declare_input("own", 8, MEASUREMENT_UNIT)
        self.declare_output("e", 4, POSE_UNIT)
        self.declare_output("e_rate", 4, POSE_RATE_UNIT)

    def output(self, t, xc, xd, u, theta):
        S = self.params["spacing"]
        n = S.shape[0]
        own = u["own"]
        e = sum(u[f"ahead{k + 1}"][:4] - own[:4] - dm(S[k].reshape(4, 1)) for k in range(n)) / n
        de = sum(u[f"ahead{k + 1}"][4:] - own[4:] for k in range(n)) / n
        return {"e": e, "e_rate": de}


@register
class ReferenceFilter(Block):
    """The leader's reference of Fig 6.8: r = F(s) w with F_c(s) = 1/(s + a) per channel.

    ``command`` w is a velocity command [ẏ_d ẋ_d ż_d ψ̇_d]; the output
    ``reference`` is [r; ṙ] with ṙ = w − a r, in the layout of a vehicle's
    ``measurement`` so the leader's tracking error is formed like any other.
    a = 0.01 is the thesis' approximate integrator; a = 0 is a pure one.  The
    master discretizes the filter at the communication step (ZOH), as the
    thesis does at 100 ms.
    """

    parameters = (Parameter("pole", 0.01, "1/s", doc="a of F_c(s) = 1/(s + a)"),)

    def setup(self):
        if self.params["pole"] < 0:
            raise ParameterError(f"parameter 'pole' of block {self.name!r} (ReferenceFilter) must be ≥ 0",
                                 block=self.name, where=("params", "pole"))
        self.declare_input("command", 4, POSE_RATE_UNIT)
        self.declare_continuous_state("r", 4, 0.0, POSE_UNIT)
        self.declare_output("reference", 8, MEASUREMENT_UNIT)

    def derivatives(self, t, xc, xd, u, theta):
        return u["command"] - self.params["pole"] * xc

    def output(self, t, xc, xd, u, theta):
        return {"reference": ca.vertcat(xc, u["command"] - self.params["pole"] * xc)}
