"""The co-simulation master's batches: the three implementations of the stepping protocol.

Every batch of identical blocks is a
:class:`~meshflight.components.stepping.SteppedGroup`; :func:`make_group`
picks the implementation from what the block *is*, never from which methods
it happens to have:

* :class:`ExternalGroup` — the block derives from
  :class:`~meshflight.components.stepping.SelfStepping` and
  ``steps_itself()``: the batch is stepped by the group the block returns
  (FMUs, the rigid-body R-50 with RK4);
* :class:`AffineGroup` — affine and time invariant in every mode: exact
  zero-order-hold matrices per mode (:attr:`AffineGroup.mats`, which the
  sparse step and the ensembles read too);
* :class:`CasadiGroup` — anything else: the block's casadi functions mapped
  over the batch, continuous states by CVODES.  Its blocks share one
  structure (:func:`._step_order.batch_key`), not necessarily their data
  parameters: their parameter vectors are stacked
  (:class:`~meshflight.components.context.BatchCompiled`).

All three share the layout of :class:`_Group` (signal positions, states,
the channel each block reads).
"""
from __future__ import annotations

import numpy as np

from meshflight.components.context import BatchCompiled
from meshflight.components.discretize import zoh_matrices
from meshflight.components.errors import SimulationError
from meshflight.components.stepping import SteppedGroup

from ._step_order import steps_itself


class _Group(SteppedGroup):
    """Identical blocks evaluated as one batch: the layout every implementation shares.

    Attributes
    ----------
    kind : str
        ``"affine"``, ``"casadi"`` or ``"external"``.
    affine : bool
        True for :class:`AffineGroup` (the sparse step and the ensembles may use its matrices).
    stepper : SteppedGroup or None
        The block's own group (:class:`ExternalGroup` only).
    table : ndarray or None
        A time-only source's outputs on the whole grid (:meth:`CasadiGroup.tabulate`).
    """

    kind = ""
    affine = False
    stepper: SteppedGroup | None = None
    table: np.ndarray | None = None

    def __init__(self, blocks, engine):
        self.blocks = blocks
        self.names = [b.name for b in blocks]
        cb = blocks[0].compiled()
        self.cb = cb
        nb = len(blocks)
        self.nb = nb
        self.in_idx = np.array([[engine.in_index[(b.name, i)] for i in range(cb.n_u)] for b in blocks],
                               dtype=np.intp).reshape(nb, cb.n_u)
        self.out_idx = np.array([[engine.out_offset[b.name] + j for j in range(cb.n_y)] for b in blocks],
                                dtype=np.intp).reshape(nb, cb.n_y)
        self.Xc = np.array([b.initial_continuous for b in blocks], float).reshape(nb, cb.n_cont)
        self.Xd = np.array([b.initial_discrete for b in blocks], float).reshape(nb, cb.n_disc)
        # a channel reads its own mode; a block with ``mode_of`` reads that channel's mode
        src = [b.name if b.n_modes > 1 else b.mode_of for b in blocks]
        self.n_modes = (blocks[0].n_modes if blocks[0].n_modes > 1 else
                        engine.d.blocks[src[0]].n_modes if src[0] is not None else 1)
        self.theta_idx = (np.array([engine.channel_index[n] for n in src], dtype=np.intp)
                          if src[0] is not None else None)

    @property
    def advances(self) -> bool:
        """True when :meth:`advance` has something to do (states, or a group that steps itself)."""
        return bool(self.cb.n_cont or self.cb.n_disc)

    def tabulate(self, h: float, n: int) -> None:
        """Evaluate a pure time source on the grid once (:meth:`CasadiGroup.tabulate`); others: nothing."""

    def _theta(self, theta) -> np.ndarray:
        return theta[self.theta_idx] if self.theta_idx is not None else np.zeros(self.nb)


class ExternalGroup(_Group):
    """A batch of a :class:`~meshflight.components.stepping.SelfStepping` block, stepped by the block's group."""

    kind = "external"

    def __init__(self, blocks, engine):
        super().__init__(blocks, engine)
        b = blocks[0]
        stepper = b.stepped_group(blocks, engine.h, self.in_idx, self.out_idx)
        if not isinstance(stepper, SteppedGroup):
            raise SimulationError(f"block {b.name!r} ({b.type_name}): stepped_group returned "
                                  f"{type(stepper).__name__}, not a SteppedGroup", file=engine.d.source, block=b.name)
        self.stepper = stepper

    @property
    def advances(self) -> bool:
        """Always True: the group steps itself."""
        return True

    def outputs(self, t, sig, theta):
        """The block's group writes the outputs (see :class:`~meshflight.components.stepping.SteppedGroup`)."""
        self.stepper.outputs(t, sig, theta)

    def advance(self, t, sig, theta):
        """The block's group advances itself over the step."""
        self.stepper.advance(t, sig, theta)

    def close(self) -> None:
        """Release the block's group (FMU instances)."""
        self.stepper.close()


class AffineGroup(_Group):
    """Blocks affine and time invariant in every mode, stepped by their zero-order-hold matrices.

    ``mats[m]`` holds the transposed matrices of mode m: continuous part
    Φ = exp(A_cc h) with xd and u held over the step (the affine term f0 as
    one more held input), discrete update, output map.
    """

    kind = "affine"

    def __init__(self, blocks, engine):
        super().__init__(blocks, engine)
        self.affine = True          # an instance attribute: a test turns it off to force the generic path
        cb, h = self.cb, engine.h
        self.mats = []
        for m in range(self.n_modes):
            M = cb.affine(m)
            nc, nd, nu = cb.n_cont, cb.n_disc, cb.n_u
            # continuous part with xd and u held over the step (ZOH), affine term f0 as an input
            Bin = np.hstack([M["Acd"], M["Bc"], M["f0"].reshape(-1, 1)]) if nc else np.zeros((0, nd + nu + 1))
            Phi, Gam = zoh_matrices(M["Acc"], Bin, h) if nc else (np.zeros((0, 0)), Bin)
            self.mats.append(dict(
                PhiT=Phi.T.copy(), GdT=Gam[:, :nd].T.copy(), GuT=Gam[:, nd:nd + nu].T.copy(),
                g0=Gam[:, -1].copy() if nc else np.zeros(0),
                AdcT=M["Adc"].T.copy(), AddT=M["Add"].T.copy(), BdT=M["Bd"].T.copy(), d0=M["g0"],
                CcT=M["Cc"].T.copy(), CdT=M["Cd"].T.copy(), DT=M["D"].T.copy(), y0=M["y0"],
                Phi=Phi, Gam=Gam))
        self.has_d = np.any([np.any(m["DT"]) for m in self.mats])

    def _per_mode(self, fn, theta):
        """``fn(mats[m])`` for the rows of the blocks in mode m, every mode that occurs."""
        if self.n_modes == 1:
            return fn(self.mats[0])
        th = theta[self.theta_idx]
        out = None
        for m, M in enumerate(self.mats):
            mask = th == m
            if not mask.any():
                continue
            val = fn(M)
            if out is None:
                out = np.empty_like(val)
            out[mask] = val[mask]
        return out

    def outputs(self, t, sig, theta):
        """y = y0 + D u + C_c xc + C_d xd of every block, in the mode it reads."""
        cb = self.cb
        if cb.n_y == 0:
            return
        U = sig[self.in_idx]

        def f(M):
            Y = M["y0"] + U @ M["DT"] if cb.n_u else np.broadcast_to(M["y0"], (self.nb, cb.n_y)).copy()
            if cb.n_cont:
                Y = Y + self.Xc @ M["CcT"]
            if cb.n_disc:
                Y = Y + self.Xd @ M["CdT"]
            return Y
        sig[self.out_idx] = self._per_mode(f, theta)

    def advance(self, t, sig, theta):
        """xd⁺ = d0 + A_dd xd + B_d u + A_dc xc and xc⁺ = g0 + Φ xc + Γ_u u + Γ_d xd, from the states of t."""
        cb = self.cb
        if not (cb.n_cont or cb.n_disc):
            return
        U = sig[self.in_idx]
        if cb.n_disc:
            def fd(M):
                X = M["d0"] + self.Xd @ M["AddT"]
                if cb.n_u:
                    X = X + U @ M["BdT"]
                if cb.n_cont:
                    X = X + self.Xc @ M["AdcT"]
                return X
            xd_new = self._per_mode(fd, theta)
        if cb.n_cont:
            def fc(M):
                X = M["g0"] + self.Xc @ M["PhiT"]
                if cb.n_u:
                    X = X + U @ M["GuT"]
                if cb.n_disc:
                    X = X + self.Xd @ M["GdT"]
                return X
            self.Xc = self._per_mode(fc, theta)
        if cb.n_disc:
            self.Xd = xd_new


class CasadiGroup(_Group):
    """Blocks with nonlinear or time-varying symbolic dynamics: casadi functions mapped over the batch."""

    kind = "casadi"

    def __init__(self, blocks, engine):
        super().__init__(blocks, engine)
        # blocks of one structure, their parameter vectors stacked (columns of batch.P)
        self.batch = batch = BatchCompiled(blocks)
        self.out_map, self.upd_map = batch.out_map, batch.update_map
        if self.cb.n_cont:
            self.integrator = batch.integrator(engine.h)

    def tabulate(self, h: float, n: int) -> None:
        """Evaluate a pure time source on the whole grid t_k = k h, k < n, once (casadi calls are costly)."""
        cb = self.cb
        if not (cb.time_varying and cb.n_u == 0 and cb.n_cont == 0 and cb.n_disc == 0 and self.n_modes == 1):
            return
        tk = (np.arange(n) * h).reshape(1, -1)
        vals = np.asarray(cb.out_fn.map(n)(tk, np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, n)),
                                           np.zeros((1, n))), float).reshape(cb.n_y, n).T
        self.table, self.h = vals, h

    def outputs(self, t, sig, theta):
        """The mapped output function at t (a tabulated source: its row of the table)."""
        if self.cb.n_y == 0:
            return
        if self.table is not None:
            k = int(round(t / self.h))
            if k < self.table.shape[0]:
                sig[self.out_idx] = self.table[k]
                return
        U = sig[self.in_idx]
        Y = np.asarray(self.out_map(t, self.Xc.T, self.Xd.T, U.T, self._theta(theta).reshape(1, -1)))
        sig[self.out_idx] = Y.reshape(self.cb.n_y, self.nb).T

    def advance(self, t, sig, theta):
        """Discrete update from the states of t; continuous states by CVODES with xd, u, θ held."""
        cb = self.cb
        if not (cb.n_cont or cb.n_disc):
            return
        U = sig[self.in_idx]
        th = self._theta(theta).reshape(1, -1)
        if cb.n_disc:
            xd_new = np.asarray(self.upd_map(t, self.Xc.T, self.Xd.T, U.T, th)).reshape(cb.n_disc, self.nb).T
        if cb.n_cont:
            p = np.vstack([self.Xd.T, U.T, th, np.full((1, self.nb), t)])
            res = self.integrator(x0=self.Xc.T, p=p)
            self.Xc = np.asarray(res["xf"]).reshape(cb.n_cont, self.nb).T
        if cb.n_disc:
            self.Xd = xd_new


def make_group(blocks, engine) -> _Group:
    """The stepped group of one batch of identical blocks (see the module docstring)."""
    if steps_itself(blocks[0]):
        return ExternalGroup(blocks, engine)
    cb = blocks[0].compiled()
    if cb.is_affine and not cb.time_varying:
        return AffineGroup(blocks, engine)
    return CasadiGroup(blocks, engine)
