"""The compile machinery of a block: its casadi Functions and structure (:class:`CompiledBlock`),
shared by blocks of one structure through a bounded cache (:class:`CompileCache`), and a block's view
of them at its own parameter values (:class:`BoundCompiled`).

The functions take the block's numeric dynamics parameters as their last
input, a casadi parameter vector ``p``, so blocks that differ only in those
values (a τ sweep, vehicles of different τ) share one compiled set; which
parameters are data and which stay in the cache key is said in
:mod:`meshflight.components.parameter_data`.

Part of :mod:`meshflight.components.base`, which re-exports these names;
:meth:`Block.compiled <meshflight.components.base.Block.compiled>` is the way in.
"""
from __future__ import annotations

import collections
import threading

import casadi as ca
import numpy as np

from meshflight.components.errors import MeshflightError

__all__ = ["BoundCompiled", "CompileCache", "COMPILE_CACHE", "CompiledBlock", "element_of", "parameter_values",
           "symbolic_dynamics", "symbolic_values"]


class CompileCache:
    """Bounded (least recently used) cache of :class:`CompiledBlock` by :meth:`Block.structure`.

    Blocks of one structure (type, sizes, structural parameters; see
    :mod:`meshflight.components.parameter_data`) share one set of casadi
    Functions, within a diagram and across diagrams: a sweep over a data
    parameter (τ, a probability) or a reloaded topology compiles nothing new.
    The cache holds at most ``maxsize`` entries, so a sweep over a structural
    parameter (a transfer function's coefficients) keeps memory bounded.  A
    block keeps its own reference, so eviction never invalidates a diagram in
    use.  Thread-safe.

    Parameters
    ----------
    maxsize : int
        Entries kept (default 512; linearizing the shipped 9-UAV mesh needs 16).
    """

    def __init__(self, maxsize: int = 512):
        self.maxsize = int(maxsize)
        self._data: "collections.OrderedDict[tuple, CompiledBlock]" = collections.OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get(self, key: tuple, build) -> "CompiledBlock":
        """The entry under ``key``, built by ``build()`` (and kept) on a miss."""
        with self._lock:
            cb = self._data.get(key)
            if cb is not None:
                self._data.move_to_end(key)
                self.hits += 1
                return cb
        cb = build()                     # outside the lock: compiling may take a while
        with self._lock:
            self.misses += 1
            self._data[key] = cb
            self._data.move_to_end(key)
            while len(self._data) > self.maxsize:
                self._data.popitem(last=False)
        return cb

    def __len__(self) -> int:
        return len(self._data)

    def clear(self) -> None:
        """Forget every entry and reset the counters."""
        with self._lock:
            self._data.clear()
            self.hits = self.misses = 0


#: the process' compile cache (bounded; see :class:`CompileCache`)
COMPILE_CACHE = CompileCache()


def element_of(entry: str) -> tuple[str, int | None]:
    """``(parameter, index)`` of an entry of ``p``: ``"tau"`` is ``("tau", None)``, ``"num[1]"`` ``("num", 1)``.

    A vector parameter whose block type reads it element by element
    (:func:`~meshflight.components.parameter_data.vector_data`) has one entry
    per element in ``p``.
    """
    if entry.endswith("]") and "[" in entry:
        name, idx = entry[:-1].split("[", 1)
        return name, int(idx)
    return entry, None


def parameter_values(values, data: tuple[str, ...]) -> np.ndarray:
    """The vector ``p``: the entries ``data`` (names or ``name[i]`` elements) read from ``values``.

    Parameters
    ----------
    values : mapping
        Parameter name → value (a number, or a vector for element entries).
    data : tuple of str
        The entries of ``p`` (:attr:`CompiledBlock.data`).

    Returns
    -------
    numpy.ndarray
    """
    out = []
    for entry in data:
        name, i = element_of(entry)
        out.append(float(values[name] if i is None else values[name][i]))
    return np.array(out, float)


def symbolic_values(params, syms: dict) -> dict:
    """The values a block reads when the entries ``syms`` of ``p`` are casadi symbols.

    A plain entry is its symbol; a vector parameter with element entries is a
    list whose elements are the symbols where ``p`` has them and the
    numbers (floats) elsewhere.
    """
    out: dict = {}
    for entry, sym in syms.items():
        name, i = element_of(entry)
        if i is None:
            out[name] = sym
        else:
            vec = out.setdefault(name, [float(x) for x in params[name]])
            vec[i] = sym
    return out


def symbolic_dynamics(block, data: tuple[str, ...] = ()) -> dict:
    """A block's dynamics in casadi symbols, its data parameters ``data`` as symbols too.

    Parameters
    ----------
    block : Block
        The block (not changed: its dynamics are evaluated on
        :meth:`~meshflight.components.base.Block.bound` with symbolic values).
    data : tuple of str
        Parameters read as the symbol vector ``p`` (in this order); the
        others keep their numeric values.

    Returns
    -------
    dict
        ``t, xc, xd, uvec, theta, p`` (symbols), ``u`` (input symbols by
        port), ``y, dx, xn`` (stacked outputs, derivatives, discrete update).

    Raises
    ------
    MeshflightError
        If an output is missing or a size differs from its declaration.
    """
    nu = sum(p.size for p in block.inputs.values())
    t, theta = ca.SX.sym("t"), ca.SX.sym("theta")
    xc, xd, uvec = ca.SX.sym("xc", block.n_cont), ca.SX.sym("xd", block.n_disc), ca.SX.sym("u", nu)
    syms = {n: ca.SX.sym(n) for n in data}
    view = block.bound(symbolic_values(block.params, syms)) if syms else block
    u, k = {}, 0
    for n, p in block.inputs.items():
        u[n] = uvec[k:k + p.size]
        k += p.size
    y = view.output(t, xc, xd, u, theta)
    missing = [n for n in block.outputs if n not in y]
    if missing:
        raise MeshflightError(f"block {block.name!r} ({block.type_name}) defines no value for output "
                              f"{missing[0]!r}", block=block.name, port=missing[0])
    y_parts = []
    for n, p in block.outputs.items():
        e = ca.SX(y[n]) if not isinstance(y[n], ca.SX) else y[n]
        if e.numel() != p.size:
            raise MeshflightError(f"block {block.name!r} ({block.type_name}) computes {e.numel()} values for "
                                  f"output {n!r} of size {p.size}", block=block.name, port=n)
        y_parts.append(ca.reshape(e, p.size, 1))
    dx = ca.SX(view.derivatives(t, xc, xd, u, theta))
    xn = ca.SX(view.update(t, xc, xd, u, theta))
    if dx.numel() != block.n_cont or xn.numel() != block.n_disc:
        raise MeshflightError(f"block {block.name!r} ({block.type_name}): derivatives/update sizes "
                              f"({dx.numel()}, {xn.numel()}) differ from its states "
                              f"({block.n_cont}, {block.n_disc})", block=block.name)
    return dict(t=t, xc=xc, xd=xd, uvec=uvec, theta=theta, u=u,
                p=ca.vertcat(*syms.values()) if syms else ca.SX(0, 1),
                y=ca.vertcat(*y_parts) if y_parts else ca.SX(0, 1),
                dx=ca.reshape(dx, block.n_cont, 1), xn=ca.reshape(xn, block.n_disc, 1))


class CompiledBlock:
    """Casadi functions and structure derived once from a block's symbolic dynamics.

    Shared by every block of the same :meth:`~meshflight.components.base.Block.structure`;
    a block reaches them through its :class:`BoundCompiled` view.

    Parameters
    ----------
    block : Block
        The first block of this structure.
    data : tuple of str
        Its data parameters, the entries of ``p`` in order.

    Attributes
    ----------
    out_p, deriv_p, update_p : casadi.Function
        ``(t, xc, xd, u, theta, p) -> y | dxc | xd_next`` with ``u`` and ``y``
        all ports stacked in declaration order and ``p`` the data parameters.
    jac_p : casadi.Function
        The nine Jacobians of (dxc, xd_next, y) with respect to (xc, xd, u).
    data : tuple of str
        Names of the entries of ``p``.
    feedthrough : dict[str, tuple[str, ...]]
        For each output, the inputs it really depends on (declared ∩ symbolic).
    is_affine : bool
        True if, for each fixed mode θ, the dynamics and outputs are affine in
        (xc, xd, u) with Jacobians independent of t; :meth:`BoundCompiled.affine`
        then gives the matrices.  Sources are affine but ``time_varying``.
    """

    def __init__(self, block, data: tuple[str, ...] = ()):   # a Block (not imported: no cycle)
        s = symbolic_dynamics(block, tuple(data))
        self.data, self.n_p = tuple(data), len(data)
        t, xc, xd, uvec, theta, p, u = s["t"], s["xc"], s["xd"], s["uvec"], s["theta"], s["p"], s["u"]
        yexpr, dx, xn = s["y"], s["dx"], s["xn"]
        args = [t, xc, xd, uvec, theta, p]
        names = ["t", "xc", "xd", "u", "theta", "p"]
        self.out_p = ca.Function(f"{block.type_name}_out", args, [yexpr], names, ["y"])
        self.deriv_p = ca.Function(f"{block.type_name}_deriv", args, [dx], names, ["dxc"])
        self.update_p = ca.Function(f"{block.type_name}_update", args, [xn], names, ["xd_next"])
        nu = uvec.numel()
        self.n_u, self.n_y = nu, yexpr.numel()
        self.n_cont, self.n_disc = block.n_cont, block.n_disc
        self.input_slices = self._slices(block.inputs)
        self.output_slices = self._slices(block.outputs)
        # direct feedthrough: declared (default all) intersected with symbolic dependence
        self.feedthrough = {}
        for n, port in block.outputs.items():
            declared = set(block.inputs) if port.feedthrough is None else set(port.feedthrough)
            e = yexpr[self.output_slices[n]]
            real = {i for i in block.inputs if ca.depends_on(e, u[i])} if e.numel() and nu else set()
            self.feedthrough[n] = tuple(i for i in block.inputs if i in declared and i in real)
        allexpr = ca.vertcat(yexpr, dx, xn)
        self.uses_theta = bool(ca.depends_on(allexpr, theta)) if allexpr.numel() else False
        self.time_varying = bool(ca.depends_on(allexpr, t)) if allexpr.numel() else False
        # exact Jacobians (for the linearizer), as functions of the operating point
        z = ca.vertcat(xc, xd, uvec)
        self.jac_p = ca.Function(f"{block.type_name}_jac", args,
                                 [ca.jacobian(dx, xc), ca.jacobian(dx, xd), ca.jacobian(dx, uvec),
                                  ca.jacobian(xn, xc), ca.jacobian(xn, xd), ca.jacobian(xn, uvec),
                                  ca.jacobian(yexpr, xc), ca.jacobian(yexpr, xd), ca.jacobian(yexpr, uvec)])
        if allexpr.numel() and z.numel():
            # affine for each fixed mode θ (channels scale signals by θ); p is a constant of the block
            self.is_affine = bool(not ca.depends_on(ca.jacobian(allexpr, z), ca.vertcat(z, t)))
        else:
            self.is_affine = True
        self._affine_cache: dict[tuple, dict] = {}

    @staticmethod
    def _slices(ports) -> dict[str, slice]:
        out, k = {}, 0
        for n, port in ports.items():
            out[n] = slice(k, k + port.size)
            k += port.size
        return out

    def affine(self, theta: int, p: np.ndarray) -> dict[str, np.ndarray]:
        """Matrices of an affine block at mode θ and parameters ``p``: dxc = Acc xc + Acd xd + Bc u + f0, etc.

        Only valid when :attr:`is_affine` (for a given θ).  At most 256 (θ, p) are kept (the oldest go first).
        """
        key = (int(theta), np.asarray(p, float).tobytes())
        mats = self._affine_cache.get(key)
        if mats is not None:
            return mats
        zc, zd, zu = np.zeros(self.n_cont), np.zeros(self.n_disc), np.zeros(self.n_u)
        args = (0.0, zc, zd, zu, theta, p)
        J = [np.array(m, dtype=float).reshape(m.shape) for m in self.jac_p(*args)]
        mats = dict(Acc=J[0], Acd=J[1], Bc=J[2], Adc=J[3], Add=J[4], Bd=J[5], Cc=J[6], Cd=J[7], D=J[8],
                    f0=np.asarray(self.deriv_p(*args), float).reshape(-1),
                    g0=np.asarray(self.update_p(*args), float).reshape(-1),
                    y0=np.asarray(self.out_p(*args), float).reshape(-1))
        cache = self._affine_cache
        cache[key] = mats
        if len(cache) > 256:
            cache.pop(next(iter(cache)), None)      # insertion order: the oldest; a race only drops an entry
        return mats


class _BoundFunction:
    """A compiled function with its last input (the parameter vector) fixed: ``f(t, xc, xd, u, theta)``."""

    __slots__ = ("f", "p")

    def __init__(self, f: ca.Function, p: np.ndarray):
        self.f, self.p = f, p

    def __call__(self, *args):
        return self.f(*args, self.p)

    def map(self, n: int) -> "_BoundFunction":
        """``n`` evaluations at once (casadi ``map``); the parameters are repeated for each."""
        return _BoundFunction(self.f.map(n), self.p)


class BoundCompiled:
    """One block's view of a shared :class:`CompiledBlock`: the functions at the block's parameter values.

    ``out_fn``, ``deriv_fn``, ``update_fn``, ``jac_fn`` are called as
    ``(t, xc, xd, u, theta)`` (numbers or casadi symbols) and have ``map(n)``;
    every structural attribute (sizes, slices, feedthrough, ``is_affine`` …)
    is the shared set's.  A batch of blocks of one structure evaluates
    ``structure.out_p`` etc. with their vectors ``p`` stacked as columns.

    Parameters
    ----------
    structure : CompiledBlock
        The shared compiled set.
    p : numpy.ndarray
        The block's values of ``structure.data``, in order.
    """

    def __init__(self, structure: CompiledBlock, p: np.ndarray):
        self.structure = structure
        self.p = np.asarray(p, float).reshape(-1)
        pc = self.p.reshape(-1, 1)
        self.out_fn = _BoundFunction(structure.out_p, pc)
        self.deriv_fn = _BoundFunction(structure.deriv_p, pc)
        self.update_fn = _BoundFunction(structure.update_p, pc)
        self.jac_fn = _BoundFunction(structure.jac_p, pc)

    def __getattr__(self, name: str):
        if name == "structure":          # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.structure, name)

    def affine(self, theta: int = 0) -> dict[str, np.ndarray]:
        """Matrices of an affine block at mode θ at this block's parameters (see :meth:`CompiledBlock.affine`)."""
        return self.structure.affine(theta, self.p)
