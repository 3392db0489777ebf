"""MIMO blocks of the thesis' Chapter 3: transfer-function matrices, diagonal controllers, the coupled vehicle.

* :class:`TransferFunctionMatrix` — a proper p×m transfer-function matrix
  G(s) = [num_ij(s)/den_ij(s)], realized by stacking one controllable-canonical
  realization per non-zero entry (or, with ``minimal = true``, a minimal
  realization of that stack by python-control/slycot).
* :class:`DiagonalTransferFunction` — the same SISO K(s) on each of ``size``
  channels, K(s) I (Eq 3.16), with a ``gain`` (the λK split of §3.5).
* :class:`CoupledVehicle` — P(s) = H(s)(U(s) + D(s)) with H(s) = H̃(s)/s²
  (Eq 3.2), by default the 2×2 coupled model of Eq 3.15.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.errors import ParameterError

from .base import Block, Parameter, REQUIRED, register, dm
from .controllers import _LTIRealization, _coefficients, _companion, _trim, tf_realization
from .parameter_data import vector_data

#: H̃(s) of Eq 3.15: H(s) = (1/s²) [[1/(0.1s+1), 0.1/(s+1)], [0.2/(2s+1), 1/(0.2s+1)]]
EQ_3_15_NUM = [[[1.0], [0.1]], [[0.2], [1.0]]]
EQ_3_15_DEN = [[[0.1, 1.0], [1.0, 1.0]], [[2.0, 1.0], [0.2, 1.0]]]


def _entries(name: str, btype: str, table, what: str) -> list[list[np.ndarray]]:
    """Validate a list of rows of coefficient lists (highest power first)."""
    where = f"parameter {what!r} of block {name!r} ({btype})"
    if not isinstance(table, (list, tuple)) or not table or not all(isinstance(r, (list, tuple)) for r in table):
        raise ParameterError(f"{where} must be a list of rows of coefficient lists, e.g. [[[1.0], [0.1]], ...]",
                             block=name, where=("params", what))
    out = []
    for i, row in enumerate(table):
        cells = []
        for j, c in enumerate(row):
            c = [c] if isinstance(c, (int, float)) and not isinstance(c, bool) else c
            try:
                arr = np.atleast_1d(np.asarray(c, dtype=float))
            except (TypeError, ValueError):
                raise ParameterError(f"{where}: entry ({i + 1}, {j + 1}) must be a list of numbers, got {c!r}",
                                     block=name, where=("params", what)) from None
            if arr.ndim != 1 or not np.all(np.isfinite(arr)):
                raise ParameterError(f"{where}: entry ({i + 1}, {j + 1}) must be a finite list of numbers, "
                                     f"got {c!r}", block=name, where=("params", what))
            cells.append(arr)
        out.append(cells)
    if len({len(r) for r in out}) != 1:
        raise ParameterError(f"{where}: rows have different lengths ({[len(r) for r in out]})", block=name,
                             where=("params", what))
    return out


def tfm_realization(num, den, block: str = "?", minimal: bool = False):
    """State-space realization of a proper transfer-function matrix.

    Each non-zero entry g_ij = num_ij/den_ij gets its own realization
    (A_ij, B_ij, C_ij, D_ij) driven by input j and summed into output i:
    A = blkdiag(A_ij), B = [..., B_ij e_jᵀ, ...], C = [..., e_i C_ij, ...],
    D = [D_ij].  This is minimal per entry but not across entries; with
    ``minimal`` the stack is reduced by :func:`control.minreal`.

    Parameters
    ----------
    num, den : list of list of array_like
        Coefficients per entry, highest power first (python-control order).
    block : str
        Block name used in messages.
    minimal : bool
        Reduce the stacked realization to a minimal one.

    Returns
    -------
    A, B, C, D : ndarray
    """
    p, m = len(num), len(num[0])
    if len(den) != p or any(len(r) != m for r in den):
        raise ParameterError(f"block {block!r}: 'num' is {p}×{m} but 'den' is "
                             f"{len(den)}×{len(den[0]) if den else 0}", block=block)
    As, Bs, Cs = [], [], []
    D = np.zeros((p, m))
    for i in range(p):
        for j in range(m):
            if not np.any(num[i][j]):
                continue
            a, b, c, d = tf_realization(num[i][j], den[i][j], block)
            D[i, j] = d[0, 0]
            if a.shape[0] == 0:
                continue
            B = np.zeros((a.shape[0], m))
            B[:, j] = b[:, 0]
            C = np.zeros((p, a.shape[0]))
            C[i] = c[0]
            As.append(a); Bs.append(B); Cs.append(C)
    if As:
        from scipy.linalg import block_diag
        A, B, C = block_diag(*As), np.vstack(Bs), np.hstack(Cs)
    else:
        A, B, C = np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0))
    if minimal and A.shape[0]:
        import control as ct
        sys = ct.minreal(ct.ss(A, B, C, D), verbose=False)
        A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (sys.A, sys.B, sys.C, sys.D))
        A, B, C = A.reshape(sys.nstates, sys.nstates), B.reshape(sys.nstates, m), C.reshape(p, sys.nstates)
    return A, B, C, D


@register
class TransferFunctionMatrix(_LTIRealization):
    """A proper p×m transfer-function matrix G(s) = [num_ij(s)/den_ij(s)] (e.g. H̃ of Eq 3.15).

    ``num`` and ``den`` are lists of rows, each entry a coefficient list,
    highest power first: ``num = [[[1], [0.1]], [[0.2], [1]]]``,
    ``den = [[[0.1, 1], [1, 1]], [[2, 1], [0.2, 1]]]``.  A zero numerator
    makes an entry zero.  Input ``u`` (m), output ``y`` (p).
    """

    parameters = (
        Parameter("num", REQUIRED, kind="any", doc="numerators: rows of coefficient lists, highest power first"),
        Parameter("den", REQUIRED, kind="any", doc="denominators, same shape as num"),
        Parameter("gain", 1.0, doc="scalar factor applied to every entry"),
        Parameter("minimal", False, kind="bool", doc="reduce the stacked realization to a minimal one"),
        Parameter("input_unit", "", kind="str", doc="unit of the input (empty: any)"),
        Parameter("output_unit", "", kind="str", doc="unit of the output (empty: any)"),
    )

    def setup(self):
        p = self.params
        num = _entries(self.name, self.type_name, p["num"], "num")
        den = _entries(self.name, self.type_name, p["den"], "den")
        num = [[c * p["gain"] for c in row] for row in num]
        self.A, self.B, self.C, self.D = tfm_realization(num, den, self.name, p["minimal"])
        self.declare_input("u", self.B.shape[1], p["input_unit"])
        self.declare_output("y", self.C.shape[0], p["output_unit"])
        if self.A.shape[0]:
            self.declare_continuous_state("x", self.A.shape[0])


def _check_diagonal(block, values) -> None:
    """What :meth:`DiagonalTransferFunction.setup` refuses in ``num``, ``den``, ``gain`` (a context's values too)."""
    tf_realization(np.asarray(values["num"], float) * float(values["gain"]), values["den"], block.name)


@vector_data("num", "den", check=_check_diagonal)
@register
class DiagonalTransferFunction(Block):
    """K(s) I: the same proper SISO K(s) = num/den on each of ``size`` channels (Eq 3.16).

    ``gain`` scales K (the split K_p = λK, K_l = (1−λ)K of §3.5).
    Input ``u`` and output ``y`` have ``size`` entries.  As
    :class:`~.controllers.TransferFunction`, the coefficients and the gain
    are data; their number and zeros are structure.
    """

    parameters = (
        Parameter("num", REQUIRED, kind="vector", doc="numerator coefficients, highest power first"),
        Parameter("den", [1.0], kind="vector", doc="denominator coefficients, highest power first"),
        Parameter("size", 2, kind="int", doc="number of channels"),
        Parameter("gain", 1.0, doc="scalar factor applied to num"),
        Parameter("input_unit", "", kind="str", doc="unit of the input (empty: any)"),
        Parameter("output_unit", "", kind="str", doc="unit of the output (empty: any)"),
    )

    def setup(self):
        p = self.params
        if p["size"] < 1:
            raise ParameterError(f"parameter 'size' of block {self.name!r} (DiagonalTransferFunction) must be ≥ 1",
                                 block=self.name, where=("params", "size"))
        _check_diagonal(self, p)                       # checks num·gain too
        n = p["size"]
        self.declare_input("u", n, p["input_unit"])
        self.declare_output("y", n, p["output_unit"])
        order = len(_trim(np.asarray(p["den"], float))) - 1
        if order:
            self.declare_continuous_state("x", n * order)

    def _numbers(self):
        p = self.params
        a, b, c, d = tf_realization(p["num"] * float(p["gain"]), p["den"], self.name)
        eye = np.eye(p["size"])
        return np.kron(eye, a), np.kron(eye, b), np.kron(eye, c), np.kron(eye, d)

    A = property(lambda self: self._numbers()[0], doc="State matrix I ⊗ a (numbers).")
    B = property(lambda self: self._numbers()[1], doc="Input matrix I ⊗ b (numbers).")
    C = property(lambda self: self._numbers()[2], doc="Output matrix I ⊗ c of the realization of gain · num / den.")
    D = property(lambda self: self._numbers()[3], doc="Feedthrough I ⊗ d of the realization of gain · num / den.")

    def _channels(self, xc, u):
        """(x_k, u_k, a, b, c, d) per channel: the SISO realization (symbols or numbers) on each."""
        p = self.params
        g = p["gain"] if isinstance(p["gain"], ca.SX) else float(p["gain"])
        a, b, c, d = _companion(_coefficients(p["num"]), _coefficients(p["den"]), g)
        ns = a.shape[0]
        return [(xc[k * ns:(k + 1) * ns], u["u"][k], a, b, c, d) for k in range(p["size"])]

    def derivatives(self, t, xc, xd, u, theta):
        if not self.n_cont:
            return ca.SX(0, 1)
        return ca.vertcat(*[a @ x + b @ uk for x, uk, a, b, _, _ in self._channels(xc, u)])

    def output(self, t, xc, xd, u, theta):
        return {"y": ca.vertcat(*[d @ uk + (c @ x if self.n_cont else 0)
                                  for x, uk, _, _, c, d in self._channels(xc, u)])}


@register
class CoupledVehicle(Block):
    """MIMO vehicle P(s) = H(s)(U(s) + D(s)), H(s) = H̃(s)/s² (Eq 3.2); by default H̃ of Eq 3.15.

    The actuator dynamics H̃(s) (``num``/``den`` as in
    :class:`TransferFunctionMatrix`, strictly proper or proper) turn the
    commanded acceleration ``accel`` (plus the optional input-reflected
    ``disturbance``) into the vehicle acceleration, which is integrated
    twice per axis.  With the default H̃ this is the 8-state minimal
    realization of Eq 3.15 (four lags, two double integrators).

    Outputs: ``position`` (n, m), ``velocity`` (n, m/s), ``acceleration``
    (n, m/s²), none with direct feedthrough when H̃ is strictly proper.
    """

    parameters = (
        Parameter("num", EQ_3_15_NUM, kind="any", doc="numerators of H̃(s) (default Eq 3.15)"),
        Parameter("den", EQ_3_15_DEN, kind="any", doc="denominators of H̃(s) (default Eq 3.15)"),
        Parameter("p0", None, "m", kind="vector", doc="initial position (default 0)", initial=True),
        Parameter("v0", None, "m/s", kind="vector", doc="initial velocity (default 0)", initial=True),
    )

    def setup(self):
        p = self.params
        num = _entries(self.name, self.type_name, p["num"], "num")
        den = _entries(self.name, self.type_name, p["den"], "den")
        if len(num) != len(num[0]):
            raise ParameterError(f"block {self.name!r} (CoupledVehicle): H̃ must be square (as many inputs as "
                                 f"outputs, Assumption 3 of §3.3), got {len(num)}×{len(num[0])}", block=self.name)
        self.Aa, self.Ba, self.Ca, self.Da = tfm_realization(num, den, self.name)
        n = len(num)
        self.n_axes = n
        for key in ("p0", "v0"):
            if p[key] is not None and len(p[key]) != n:
                raise ParameterError(f"parameter {key!r} of block {self.name!r} (CoupledVehicle) must have {n} "
                                     f"entries, got {len(p[key])}", block=self.name, where=("params", key))
        p0 = np.zeros(n) if p["p0"] is None else p["p0"]
        v0 = np.zeros(n) if p["v0"] is None else p["v0"]
        self.declare_input("accel", n, "m/s2")
        self.declare_input("disturbance", n, "m/s2", optional=True)
        self.declare_continuous_state("position", n, p0, "m")
        self.declare_continuous_state("velocity", n, v0, "m/s")
        if self.Aa.shape[0]:
            self.declare_continuous_state("actuator", self.Aa.shape[0])
        ft = () if not np.any(self.Da) else ("accel", "disturbance")
        self.declare_output("position", n, "m", feedthrough=())
        self.declare_output("velocity", n, "m/s", feedthrough=())
        self.declare_output("acceleration", n, "m/s2", feedthrough=ft)

    def _accel(self, xc, u):
        n = self.n_axes
        w = u["accel"] + u["disturbance"]
        a = dm(self.Da) @ w
        if self.Aa.shape[0]:
            a = a + dm(self.Ca) @ xc[2 * n:]
        return a, w

    def derivatives(self, t, xc, xd, u, theta):
        n = self.n_axes
        a, w = self._accel(xc, u)
        parts = [xc[n:2 * n], a]
        if self.Aa.shape[0]:
            parts.append(dm(self.Aa) @ xc[2 * n:] + dm(self.Ba) @ w)
        return ca.vertcat(*parts)

    def output(self, t, xc, xd, u, theta):
        n = self.n_axes
        return {"position": xc[:n], "velocity": xc[n:2 * n], "acceleration": self._accel(xc, u)[0]}
