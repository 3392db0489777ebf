"""The compile machinery of a block: its casadi Functions and structure (:class:`CompiledBlock`),
shared by identical blocks through a bounded cache (:class:`CompileCache`).

Part of :mod:`meshflight.components.base`, which re-exports these names;
:meth:`Block.compiled <meshflight.components.base.Block.compiled>` is the way in.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.errors import MeshflightError

__all__ = ["CompileCache", "COMPILE_CACHE", "CompiledBlock"]


class CompileCache:
    """Bounded (least recently used) cache of :class:`CompiledBlock` by :meth:`Block.signature`.

    Identical blocks (same type, same dynamics parameters) share one set of
    casadi Functions, within a diagram and across diagrams (a sweep that
    reloads the same topology compiles nothing new).  The cache holds at most
    ``maxsize`` entries, so a sweep over a numeric parameter (τ, a gain),
    whose every value is another signature, keeps memory bounded instead of
    growing with every step.  A block keeps its own reference, so eviction
    never invalidates a diagram in use.  Thread-safe.

    Parameters
    ----------
    maxsize : int
        Entries kept (default 512; linearizing the shipped 9-UAV mesh needs 16).
    """

    def __init__(self, maxsize: int = 512):
        import collections
        import threading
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


class CompiledBlock:
    """Casadi functions and structure derived once from a block's symbolic dynamics.

    Attributes
    ----------
    out_fn, deriv_fn, update_fn : casadi.Function
        ``(t, xc, xd, u, theta) -> y | dxc | xd_next`` with ``u`` and ``y``
        all ports stacked in declaration order.
    feedthrough : dict[str, tuple[str, ...]]
        For each output, the inputs it really depends on (declared ∩ symbolic).
    is_affine : bool
        True if, for each fixed mode θ, the dynamics and outputs are affine in
        (xc, xd, u) with Jacobians independent of t; :meth:`affine` then gives
        the matrices.  Sources are affine but ``time_varying``.
    """

    def __init__(self, block):          # a meshflight.components.base.Block (not imported: no cycle)
        nu = sum(p.size for p in block.inputs.values())
        t = ca.SX.sym("t")
        xc = ca.SX.sym("xc", block.n_cont)
        xd = ca.SX.sym("xd", block.n_disc)
        uvec = ca.SX.sym("u", nu)
        theta = ca.SX.sym("theta")
        u, k = {}, 0
        for n, p in block.inputs.items():
            u[n] = uvec[k:k + p.size]
            k += p.size
        y = block.output(t, xc, xd, u, theta)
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
        yexpr = ca.vertcat(*y_parts) if y_parts else ca.SX(0, 1)
        dx = ca.SX(block.derivatives(t, xc, xd, u, theta))
        xn = ca.SX(block.update(t, xc, xd, u, theta))
        if dx.numel() != block.n_cont or xn.numel() != block.n_disc:
            raise MeshflightError(f"block {block.name!r} ({block.type_name}): derivatives/update sizes "
                                  f"({dx.numel()}, {xn.numel()}) differ from its states "
                                  f"({block.n_cont}, {block.n_disc})", block=block.name)
        dx = ca.reshape(dx, block.n_cont, 1)
        xn = ca.reshape(xn, block.n_disc, 1)
        args = [t, xc, xd, uvec, theta]
        names = ["t", "xc", "xd", "u", "theta"]
        self.out_fn = ca.Function(f"{block.type_name}_out", args, [yexpr], names, ["y"])
        self.deriv_fn = ca.Function(f"{block.type_name}_deriv", args, [dx], names, ["dxc"])
        self.update_fn = ca.Function(f"{block.type_name}_update", args, [xn], names, ["xd_next"])
        self.n_u, self.n_y = nu, yexpr.numel()
        self.n_cont, self.n_disc = block.n_cont, block.n_disc
        self.input_slices = {}
        k = 0
        for n, p in block.inputs.items():
            self.input_slices[n] = slice(k, k + p.size)
            k += p.size
        self.output_slices = {}
        k = 0
        for n, p in block.outputs.items():
            self.output_slices[n] = slice(k, k + p.size)
            k += p.size
        # direct feedthrough: declared (default all) intersected with symbolic dependence
        self.feedthrough = {}
        for n, p in block.outputs.items():
            declared = set(block.inputs) if p.feedthrough is None else set(p.feedthrough)
            e = yexpr[self.output_slices[n]]
            real = {i for i in block.inputs if ca.depends_on(e, u[i])} if e.numel() and nu else set()
            self.feedthrough[n] = tuple(i for i in block.inputs if i in declared and i in real)
        self.uses_theta = bool(ca.depends_on(ca.vertcat(yexpr, dx, xn), theta)) if (yexpr.numel() + dx.numel() + xn.numel()) else False
        self.time_varying = bool(ca.depends_on(ca.vertcat(yexpr, dx, xn), t)) if (yexpr.numel() + dx.numel() + xn.numel()) else False
        # exact Jacobians (for the linearizer), as functions of the operating point
        z = ca.vertcat(xc, xd, uvec)
        self.jac_fn = ca.Function(f"{block.type_name}_jac", args,
                                  [ca.jacobian(dx, xc), ca.jacobian(dx, xd), ca.jacobian(dx, uvec),
                                   ca.jacobian(xn, xc), ca.jacobian(xn, xd), ca.jacobian(xn, uvec),
                                   ca.jacobian(yexpr, xc), ca.jacobian(yexpr, xd), ca.jacobian(yexpr, uvec)])
        allexpr = ca.vertcat(yexpr, dx, xn)
        if allexpr.numel():
            J = ca.jacobian(allexpr, z)
            # affine for each fixed mode θ (channels scale signals by θ)
            self.is_affine = bool(not ca.depends_on(J, ca.vertcat(z, t))) if z.numel() else True
        else:
            self.is_affine = True
        self._affine_cache: dict[int, dict[str, np.ndarray]] = {}

    def affine(self, theta: int = 0) -> dict[str, np.ndarray]:
        """Matrices of an affine block at mode θ: dxc = Ac xc + Ad xd + Bc u + c0, etc.

        Only valid when :attr:`is_affine` (for a given θ).
        """
        if theta in self._affine_cache:
            return self._affine_cache[theta]
        zc, zd, zu = np.zeros(self.n_cont), np.zeros(self.n_disc), np.zeros(self.n_u)
        J = [np.array(m, dtype=float).reshape(m.shape) for m in self.jac_fn(0.0, zc, zd, zu, theta)]
        f0 = np.asarray(self.deriv_fn(0.0, zc, zd, zu, theta), float).reshape(-1)
        g0 = np.asarray(self.update_fn(0.0, zc, zd, zu, theta), float).reshape(-1)
        y0 = np.asarray(self.out_fn(0.0, zc, zd, zu, theta), float).reshape(-1)
        mats = dict(Acc=J[0], Acd=J[1], Bc=J[2], Adc=J[3], Add=J[4], Bd=J[5], Cc=J[6], Cd=J[7], D=J[8],
                    f0=f0, g0=g0, y0=y0)
        self._affine_cache[theta] = mats
        return mats
