"""Linear controller and signal blocks: transfer functions, gains, sums, spacing errors."""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.errors import ParameterError

from .base import Block, Parameter, REQUIRED, register, dm
from .parameter_data import vector_data


def _trim(c: np.ndarray) -> np.ndarray:
    nz = np.flatnonzero(np.abs(c) > 0)
    return c[nz[0]:] if nz.size else np.zeros(1)


def tf_realization(num, den, block: str = "?"):
    """Controllable-canonical state-space realization of a proper SISO transfer function.

    Coefficients are highest power first, as in python-control.

    Parameters
    ----------
    num, den : array_like
        Numerator and denominator coefficients.
    block : str
        Block name for error messages.

    Returns
    -------
    A, B, C, D : ndarray
    """
    num, den = _trim(np.asarray(num, float)), _trim(np.asarray(den, float))
    if not np.any(den):
        raise ParameterError(f"denominator of block {block!r} (TransferFunction) is zero", block=block)
    if len(num) > len(den):
        raise ParameterError(f"transfer function of block {block!r} is improper: numerator degree "
                             f"{len(num) - 1} > denominator degree {len(den) - 1}", block=block)
    n = len(den) - 1
    with np.errstate(all="ignore"):  # a tiny leading coefficient overflows: say so below, print no warning
        if n == 0:
            D0 = np.array([[num[-1] / den[-1]]])
            if not np.all(np.isfinite(D0)):
                raise ParameterError(f"transfer function of block {block!r} has a non-finite gain "
                                     f"(num/den = {num[-1]!r}/{den[-1]!r})", block=block)
            return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), D0
        # controllable canonical form (the same realization as scipy.signal.tf2ss)
        num = np.concatenate([np.zeros(n + 1 - len(num)), num]) / den[0]
        a = den / den[0]
        d = num[0]
        b = num[1:] - d * a[1:]
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.isfinite(d)):
        raise ParameterError(f"parameter 'den' of block {block!r} (TransferFunction): the leading coefficient "
                             f"{float(den[0])!r} is too small for the others (normalizing by it overflows)", block=block,
                             where=("params", "den"))
    A = np.zeros((n, n))
    A[0, :] = -a[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = b.reshape(1, n)
    D = np.array([[d]])
    return (np.atleast_2d(A).reshape(n, n), np.atleast_2d(B).reshape(n, 1),
            np.atleast_2d(C).reshape(1, n), np.atleast_2d(D).reshape(1, 1))


class _LTIRealization(Block):
    """Continuous LTI block from a realization ``self.A, B, C, D`` with input ``u`` and output ``y``."""

    def derivatives(self, t, xc, xd, u, theta):
        if not self.n_cont:
            return ca.SX(0, 1)
        return dm(self.A) @ xc + dm(self.B) @ u["u"]

    def output(self, t, xc, xd, u, theta):
        y = dm(self.D) @ u["u"]
        if self.n_cont:
            y = y + dm(self.C) @ xc
        return {"y": y}


def _is_zero(c) -> bool:
    """A coefficient that is a numeric 0 (a casadi symbol is a data coefficient, never 0 by structure)."""
    return bool(c.is_zero()) if isinstance(c, ca.SX) else c == 0


def _companion(num: list, den: list, g):
    """A, B, C, D of :func:`tf_realization` ``(num · g, den)`` from coefficient lists of numbers or symbols.

    The same operations in the same order as the numbers there — each
    coefficient (num_i · g) / den_0, a = den / den_0, d the first, b = num[1:]
    − d · a[1:] — so symbols evaluate to the same bits as the numeric
    realization.  Leading numeric zeros are trimmed (which coefficients are 0
    is structure, :func:`~meshflight.components.parameter_data.vector_data`).
    """
    coef = [c * g for c in num]
    while len(coef) > 1 and _is_zero(coef[0]):
        coef = coef[1:]
    while len(den) > 1 and _is_zero(den[0]):
        den = den[1:]
    n = len(den) - 1
    if n == 0:
        return ca.SX(0, 0), ca.SX(0, 1), ca.SX(1, 0), ca.SX(coef[-1] / den[-1])
    if len(coef) == 1 and _is_zero(coef[0]):
        coef = []
    pad = [0.0 / den[0]] * (n + 1 - len(coef))
    coef = pad + [c / den[0] for c in coef]
    a = [c / den[0] for c in den]
    d = coef[0]
    A = ca.SX(n, n)
    for j in range(n):
        A[0, j] = -a[j + 1]
    for i in range(1, n):
        A[i, i - 1] = 1.0
    B = ca.SX(n, 1)
    B[0, 0] = 1.0
    C = ca.horzcat(*[coef[i] - d * a[i] for i in range(1, n + 1)])
    return A, B, C, ca.SX(d)


def _coefficients(v) -> list:
    """A coefficient vector as a list: numbers as floats, casadi symbols (a compile's data entries) as they are."""
    return [c if isinstance(c, ca.SX) else float(c) for c in v]


def _check_transfer_function(block, values) -> None:
    """What :meth:`TransferFunction.setup` refuses in ``num``, ``den``, ``gain`` (a context's new values too)."""
    tf_realization(np.asarray(values["num"], float) * float(values["gain"]), values["den"], block.name)


@vector_data("num", "den", check=_check_transfer_function)
@register
class TransferFunction(Block):
    """A proper SISO transfer function K(s) = num(s)/den(s), e.g. Eq 2.7.

    Coefficients are highest power first, as in python-control:
    ``num = [2, 1], den = [0.05, 1]`` is (2s + 1)/(0.05s + 1).  ``gain``
    scales the whole transfer function (the λK split of §3.5).  The
    coefficients and the gain are data (:mod:`.parameter_data`): the
    controllable canonical realization is written in them symbolically, so
    a context changes them without a compile; their number and which of
    them are 0 (the order, the feedthrough) are structure.
    """

    parameters = (
        Parameter("num", REQUIRED, kind="vector", doc="numerator coefficients, highest power first"),
        Parameter("den", [1.0], kind="vector", doc="denominator coefficients, highest power first"),
        Parameter("gain", 1.0, doc="scalar factor applied to num"),
        Parameter("x0", None, kind="vector", doc="initial state of the realization (default zeros)", initial=True),
        Parameter("input_unit", "", kind="str", doc="unit of the input (empty: any)"),
        Parameter("output_unit", "", kind="str", doc="unit of the output (empty: any)"),
    )

    def setup(self):
        p = self.params
        _check_transfer_function(self, p)                       # checks num·gain too
        n = len(_trim(np.asarray(p["den"], float))) - 1
        self.declare_input("u", 1, p["input_unit"])
        self.declare_output("y", 1, p["output_unit"])
        x0 = np.zeros(n) if p["x0"] is None else p["x0"]
        if len(x0) != n:
            raise ParameterError(f"parameter 'x0' of block {self.name!r} (TransferFunction) needs {n} values "
                                 f"(the order of den), got {len(x0)}", block=self.name, where=("params", "x0"))
        if n:
            self.declare_continuous_state("x", n, x0)

    def _realization(self):
        p = self.params
        g = p["gain"] if isinstance(p["gain"], ca.SX) else float(p["gain"])
        return _companion(_coefficients(p["num"]), _coefficients(p["den"]), g)

    # the realization at the current values, as numbers (what derivatives/output compute)
    A = property(lambda self: tf_realization(self.params["num"] * float(self.params["gain"]),
                                             self.params["den"], self.name)[0], doc="State matrix (numbers).")
    B = property(lambda self: tf_realization(self.params["num"] * float(self.params["gain"]),
                                             self.params["den"], self.name)[1], doc="Input matrix (numbers).")
    C = property(lambda self: tf_realization(self.params["num"] * float(self.params["gain"]),
                                             self.params["den"], self.name)[2],
                 doc="Output matrix of the realization of gain · num / den (numbers).")
    D = property(lambda self: tf_realization(self.params["num"] * float(self.params["gain"]),
                                             self.params["den"], self.name)[3],
                 doc="Feedthrough of the realization of gain · num / den (numbers).")

    def derivatives(self, t, xc, xd, u, theta):
        if not self.n_cont:
            return ca.SX(0, 1)
        A, B, _, _ = self._realization()
        return A @ xc + B @ u["u"]

    def output(self, t, xc, xd, u, theta):
        _, _, C, D = self._realization()
        y = D @ u["u"]
        if self.n_cont:
            y = y + C @ xc
        return {"y": y}


@register
class Gain(Block):
    """Static gain y = k u (scalar k, or a matrix for vector signals)."""

    parameters = (
        Parameter("k", REQUIRED, kind="matrix", doc="gain: a number or a matrix (rows = outputs)"),
        Parameter("input_unit", "", kind="str", doc="unit of the input signal"),
        Parameter("output_unit", "", kind="str", doc="unit of the output signal"),
    )

    def setup(self):
        K = self.params["k"]
        self.K = K
        self.declare_input("u", K.shape[1], self.params["input_unit"])
        self.declare_output("y", K.shape[0], self.params["output_unit"])

    def output(self, t, xc, xd, u, theta):
        return {"y": dm(self.K) @ u["u"]}


@register
class Sum(Block):
    """Weighted sum y = Σ w_k u_k of inputs ``u1`` … ``uN`` of equal size.

    ``weights = [1, -1]`` subtracts; ``[0.5, 0.5]`` averages (the e_ij of §3.3).
    """

    parameters = (
        Parameter("weights", [1.0, 1.0], kind="vector", doc="one weight per input u1..uN"),
        Parameter("size", 1, kind="int", doc="size of each input and of the output"),
        Parameter("unit", "", kind="str", doc="unit of the signals (empty: any)"),
    )

    def setup(self):
        if self.params["size"] < 1:
            raise ParameterError(f"parameter 'size' of block {self.name!r} (Sum) must be ≥ 1", block=self.name,
                                 where=("params", "size"))
        for k in range(len(self.params["weights"])):
            self.declare_input(f"u{k + 1}", self.params["size"], self.params["unit"])
        self.declare_output("y", self.params["size"], self.params["unit"])

    def output(self, t, xc, xd, u, theta):
        y = 0
        for k, w in enumerate(self.params["weights"]):
            y = y + float(w) * u[f"u{k + 1}"]
        return {"y": y}


@register
class SpacingError(Block):
    """Spacing error e = x_ahead − x_own − δ (thesis §2.3, Eq 3.x for vectors).

    ``spacing`` is δ: a number for strings, a vector (δ^R, δ^C) for meshes.
    """

    parameters = (
        Parameter("spacing", REQUIRED, "m", kind="vector", doc="desired spacing δ (vector for meshes)"),
        Parameter("unit", "m", kind="str", doc="unit of positions"),
    )

    def setup(self):
        n = len(self.params["spacing"])
        self.declare_input("ahead", n, self.params["unit"])
        self.declare_input("own", n, self.params["unit"])
        self.declare_output("e", n, self.params["unit"])

    def output(self, t, xc, xd, u, theta):
        return {"e": u["ahead"] - u["own"] - dm(self.params["spacing"].reshape(-1, 1))}


@register
class DiscreteStateSpace(Block):
    """Discrete-time LTI block at the communication step: x(k+1) = A x + B u, y = C x + D u."""

    parameters = (
        Parameter("A", REQUIRED, kind="matrix", doc="state matrix (n × n)"),
        Parameter("B", REQUIRED, kind="matrix", doc="input matrix (n × m)"),
        Parameter("C", REQUIRED, kind="matrix", doc="output matrix (q × n)"),
        Parameter("D", None, kind="matrix", doc="default zero"),
        Parameter("x0", None, kind="vector", doc="initial state (default zeros)", initial=True),
        Parameter("input_unit", "", kind="str", doc="unit of the input signal"),
        Parameter("output_unit", "", kind="str", doc="unit of the output signal"),
    )

    def setup(self):
        p = self.params
        A, B, C = p["A"], p["B"], p["C"]
        n, m, q = A.shape[0], B.shape[1], C.shape[0]
        D = np.zeros((q, m)) if p["D"] is None else p["D"]
        if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n or D.shape != (q, m):
            raise ParameterError(f"block {self.name!r} (DiscreteStateSpace): inconsistent sizes A {A.shape}, "
                                 f"B {B.shape}, C {C.shape}, D {D.shape}", block=self.name)
        self.D = D
        x0 = np.zeros(n) if p["x0"] is None else p["x0"]
        if len(x0) != n:
            raise ParameterError(f"parameter 'x0' of block {self.name!r} needs {n} values", block=self.name,
                                 where=("params", "x0"))
        self.declare_input("u", m, p["input_unit"])
        self.declare_output("y", q, p["output_unit"], feedthrough=None if np.any(D) else ())
        self.declare_discrete_state("x", n, x0)

    def update(self, t, xc, xd, u, theta):
        return dm(self.params["A"]) @ xd + dm(self.params["B"]) @ u["u"]

    def output(self, t, xc, xd, u, theta):
        return {"y": dm(self.params["C"]) @ xd + dm(self.D) @ u["u"]}
