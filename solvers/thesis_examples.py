"""Generalized plants of the seed thesis' synthesis examples (§5.7).

Both use the Bernoulli measurement channel y_c = θ y (Eq 4.1 / 5.20) with
mode 0 = packet lost (θ = 0, probability p) and mode 1 = packet received
(θ = 1, probability 1 − p).
"""
from __future__ import annotations

import numpy as np
import scipy.signal as ss

from meshflight.components.errors import MeshflightError
from .synthesis import GeneralizedPlant

__all__ = ["second_order_example", "vehicle_following_example", "SECOND_ORDER_A",
           "vehicle_model", "relative_following_example", "RELATIVE_INPUT_MAP"]

#: A of the randomly generated second-order model of §5.7.1 (eigenvalues −1.3739, 2.0946).
SECOND_ORDER_A = np.array([[-0.2656, -2.2023], [-1.1878, 0.9863]])
_SECOND_ORDER_B2 = np.array([[-0.5186], [0.3274]])
_SECOND_ORDER_C2 = np.array([[0.2341, 0.0215]])


def second_order_example(p: float, *, eps_d: float = 0.1, eps_n: float = 0.1,
                         eps_u: float = 1.0, dt: float = 1.0) -> GeneralizedPlant:
    """The second-order plant of §5.7.1 with loss probability p on y.

    x ∈ R², w = [d₁ d₂ n] ∈ R³ (ε_d-weighted plant disturbances and ε_n sensor
    noise), z = [x; ε_u u] ∈ R³.  The thesis uses ε_d = ε_n = 0.1, ε_u = 1.
    The thesis gives no sample time; ``dt`` only labels the MJLS.
    """
    _check_p(p)
    A = SECOND_ORDER_A
    B1 = np.array([[eps_d, 0.0, 0.0], [0.0, eps_d, 0.0]])
    C1 = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    D11 = np.zeros((3, 3))
    D12 = np.array([[0.0], [0.0], [eps_u]])
    D21 = np.array([[0.0, 0.0, eps_n]])
    return GeneralizedPlant.with_measurement_loss(A, B1, _SECOND_ORDER_B2, C1, D11, D12,
                                                  _SECOND_ORDER_C2, D21, p, dt)


def vehicle_model(tau: float, T: float, *, shift: float = 0.0,
                  discretization: str = "foh") -> tuple[np.ndarray, np.ndarray]:
    """Discrete car of §5.7.2: ẍ = a, τȧ + a = u, sampled every T.

    State [position, velocity, acceleration].  ``shift`` = ε > 0 moves the
    double integrator's poles from s = 0 to s = −ε (continuous time, so the
    same ε means the same model at every T).  ``discretization`` is "foh"
    (the thesis' first-order hold: the returned (A_d, B_d) are those of the
    causal FOH state; the hold's direct term from u to the sampled output is
    not part of Eq 5.19 and is left out, as there) or "zoh".
    """
    if tau <= 0 or T <= 0:
        raise MeshflightError(f"vehicle_model: tau and T must be positive, got {tau}, {T}")
    if shift < 0:
        raise MeshflightError(f"vehicle_model: shift must be ≥ 0, got {shift}")
    Ac = np.array([[-shift, 1.0, 0.0], [0.0, -shift, 1.0], [0.0, 0.0, -1.0 / tau]])
    Bc = np.array([[0.0], [0.0], [1.0 / tau]])
    if discretization not in ("foh", "zoh"):
        raise MeshflightError(f"vehicle_model: discretization must be 'foh' or 'zoh', "
                              f"got {discretization!r}")
    Ad, Bd, *_ = ss.cont2discrete((Ac, Bc, np.eye(3), np.zeros((3, 1))), T,
                                  method=discretization)
    return Ad, Bd


def vehicle_following_example(p: float, T: float, shift: float = 0.1, *, tau: float = 0.1,
                              eps_u: float = 1.0, eps_d: float = 0.1, eps_n: float = 0.1,
                              discretization: str = "foh") -> GeneralizedPlant:
    """Two-car vehicle following of §5.7.2 (Eq 5.19) with loss probability p.

    x = [x̄₁; x̄₂] ∈ R⁶ (leader, follower: position, velocity, acceleration),
    y = [θ x̄₁ + ε_n θ n₁; x̄₂ + ε_n n₂]: the leader's state arrives over the
    Bernoulli link, the follower's own state is always measured.
    w = [u₁, d₂, n₁ (3), n₂ (3)] ∈ R⁸, z = [x₁ − x₂ (spacing error); ε_u u₂].
    The leader is uncontrollable from u₂ and has two poles at z = 1; as in
    the thesis they are moved just inside the unit circle, here by placing
    them at s = −``shift`` (rad/s) before discretizing (default 0.1 rad/s),
    so curves for different T describe the same leader.  The follower is
    not shifted (its poles are controllable).
    """
    _check_p(p)
    A1, B1d = vehicle_model(tau, T, shift=shift, discretization=discretization)
    A2, B2d = vehicle_model(tau, T, shift=0.0, discretization=discretization)
    Z3, z31 = np.zeros((3, 3)), np.zeros((3, 1))
    A = np.block([[A1, Z3], [Z3, A2]])
    B1 = np.block([[B1d, z31, np.zeros((3, 6))],
                   [z31, eps_d * B2d, np.zeros((3, 6))]])
    B2 = np.vstack([z31, B2d])
    C1 = np.array([[1.0, 0, 0, -1.0, 0, 0], [0, 0, 0, 0, 0, 0]])
    D11 = np.zeros((2, 8))
    D12 = np.array([[0.0], [eps_u]])
    C2 = np.eye(6)
    D21 = np.block([[np.zeros((3, 2)), eps_n * np.eye(3), Z3],
                    [np.zeros((3, 2)), Z3, eps_n * np.eye(3)]])
    return GeneralizedPlant.with_measurement_loss(A, B1, B2, C1, D11, D12, C2, D21, p, T,
                                                  lost_rows=[0, 1, 2])


#: Measurement map of :func:`relative_following_example` from the two-car loop's
#: y = [x̄₁ (over the link); x̄₂]: y_rel = M y = [x̄₁ − x̄₂; a₂].
RELATIVE_INPUT_MAP = np.block([[np.eye(3), -np.eye(3)], [np.zeros((1, 5)), np.ones((1, 1))]])


def relative_following_example(p: float, T: float, *, tau: float = 0.1, eps_u: float = 1.0,
                               eps_d: float = 0.1, eps_n: float = 0.1,
                               discretization: str = "zoh") -> GeneralizedPlant:
    """Vehicle following of §5.7.2 in relative coordinates: no pole shift needed.

    Eq 5.19 carries the leader's absolute position and velocity, two
    integrators that u₂ cannot move, so the thesis shifts them inside the unit
    circle; a controller designed that way expects the leader to coast back to
    rest and falls behind a leader that keeps its speed.  Here the state is
    x = [r; a₂] with r = x̄₁ − x̄₂ (spacing error, relative velocity, relative
    acceleration) and a₂ the follower's acceleration::

        r̈_pos = r_acc,   τ ṙ_acc + r_acc = u₁ − u₂ − ε_d d₂,   τ ȧ₂ + a₂ = u₂ + ε_d d₂

    Every mode left is controllable from u₂, so no shift is needed.  w = [u₁, d₂,
    n₁ (3), n₂ (3)] as in Eq 5.19, z = [r_pos; ε_u u₂],
    y = [θ(r + ε_n(n₁ − n₂)); a₂ + ε_n n₂,acc]: the same information as
    Eq 5.19's y = [θ(x̄₁ + ε_n n₁); x̄₂ + ε_n n₂], less the follower's absolute
    position and velocity, which do not matter for the spacing.  A controller
    designed on this plant runs on the two-car loop through
    ``controller.with_input_map(RELATIVE_INPUT_MAP)``.  ``discretization``:
    "zoh" (default, the co-simulation's) or "foh".
    """
    _check_p(p)
    if tau <= 0 or T <= 0:
        raise MeshflightError(f"relative_following_example: tau and T must be positive, got {tau}, {T}")
    if discretization not in ("foh", "zoh"):
        raise MeshflightError(f"relative_following_example: discretization must be 'foh' or 'zoh', "
                              f"got {discretization!r}")
    Ac = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                   [0.0, 0.0, -1.0 / tau, 0.0], [0.0, 0.0, 0.0, -1.0 / tau]])
    # inputs [u1, d2, u2]
    Bc = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                   [1.0 / tau, -eps_d / tau, -1.0 / tau], [0.0, eps_d / tau, 1.0 / tau]])
    Ad, Bd, *_ = ss.cont2discrete((Ac, Bc, np.eye(4), np.zeros((4, 3))), T, method=discretization)
    B1 = np.hstack([Bd[:, :2], np.zeros((4, 6))])
    B2 = Bd[:, 2:]
    C1 = np.array([[1.0, 0, 0, 0], [0, 0, 0, 0]])
    D11 = np.zeros((2, 8))
    D12 = np.array([[0.0], [eps_u]])
    C2 = np.eye(4)
    D21 = np.zeros((4, 8))
    D21[:3, 2:5] = eps_n * np.eye(3)
    D21[:3, 5:8] = -eps_n * np.eye(3)
    D21[3, 7] = eps_n
    return GeneralizedPlant.with_measurement_loss(Ad, B1, B2, C1, D11, D12, C2, D21, p, T,
                                                  lost_rows=[0, 1, 2])


def _check_p(p):
    if not (0.0 <= p <= 1.0):
        raise MeshflightError(f"loss probability must be in [0, 1], got {p}")
