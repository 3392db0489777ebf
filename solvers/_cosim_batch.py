"""The generic co-simulation step with an ensemble axis: R runs of every batch of identical blocks at once.

Used by the ensembles of :mod:`.ensemble` when the sparse step of
:mod:`._cosim_linear` does not apply (nonlinear blocks, an exact LTI set above
200 states).  Each batch of nb identical blocks becomes a batch of R·nb blocks
(run-major: block b of run r is row r·nb + b), evaluated by the same numpy
products or casadi maps as :class:`~meshflight.solvers.cosim._Group` uses for
one run; the signals are an (R, n_sig) array.  FMU batches step themselves
and take no ensemble axis: such diagrams run realization by realization.

The sums are grouped as in the single run but over larger matrices, so a run
of the batch agrees with the single run to rounding, not bit for bit.
"""
from __future__ import annotations

import numpy as np

from meshflight.components.errors import SimulationError


class _Batch:
    """One batch of identical blocks, R runs of it."""

    def __init__(self, g, R: int, make_integrator):
        self.g, self.R = g, R
        cb = g.cb
        self.Xc = np.tile(g.Xc, (R, 1))
        self.Xd = np.tile(g.Xd, (R, 1))
        n = R * g.nb
        if not g.affine:
            batch = g.batch.tiled(R)            # the group's stacked parameters, once per run
            self.out_map, self.upd_map = batch.out_map, batch.update_map
            if cb.n_cont:
                self.integrator = make_integrator(batch)

    def _theta(self, theta):
        g = self.g
        return theta[:, g.theta_idx].reshape(-1) if g.theta_idx is not None else np.zeros(self.R * g.nb)

    def _u(self, sig):
        g = self.g
        return sig[:, g.in_idx].reshape(self.R * g.nb, g.cb.n_u)

    def _affine(self, fn, theta):
        g = self.g
        if g.n_modes == 1:
            return fn(g.mats[0])
        th = self._theta(theta)
        out = None
        for m, M in enumerate(g.mats):
            mask = th == m
            if mask.any():
                val = fn(M)
                out = np.empty_like(val) if out is None else out
                out[mask] = val[mask]
        return out

    def outputs(self, t, k, sig, theta):
        g, cb, R = self.g, self.g.cb, self.R
        if cb.n_y == 0:
            return
        table = g.table
        if table is not None and k < table.shape[0]:
            sig[:, g.out_idx] = table[k]
            return
        if g.affine:
            U = self._u(sig)

            def f(M):
                Y = M["y0"] + U @ M["DT"] if cb.n_u else np.broadcast_to(M["y0"], (R * g.nb, cb.n_y)).copy()
                if cb.n_cont:
                    Y = Y + self.Xc @ M["CcT"]
                if cb.n_disc:
                    Y = Y + self.Xd @ M["CdT"]
                return Y
            Y = self._affine(f, theta)
        else:
            Y = np.asarray(self.out_map(t, self.Xc.T, self.Xd.T, self._u(sig).T,
                                        self._theta(theta).reshape(1, -1))).reshape(cb.n_y, -1).T
        sig[:, g.out_idx] = Y.reshape(R, g.nb, cb.n_y)

    def advance(self, t, sig, theta):
        g, cb = self.g, self.g.cb
        U = self._u(sig)
        if g.affine:
            xd_new = None
            if cb.n_disc:
                xd_new = self._affine(lambda M: M["d0"] + self.Xd @ M["AddT"] + (U @ M["BdT"] if cb.n_u else 0)
                                      + (self.Xc @ M["AdcT"] if cb.n_cont else 0), theta)
            if cb.n_cont:
                self.Xc = self._affine(lambda M: M["g0"] + self.Xc @ M["PhiT"] + (U @ M["GuT"] if cb.n_u else 0)
                                       + (self.Xd @ M["GdT"] if cb.n_disc else 0), theta)
            if xd_new is not None:
                self.Xd = xd_new
            return
        th = self._theta(theta).reshape(1, -1)
        n = self.R * g.nb
        xd_new = np.asarray(self.upd_map(t, self.Xc.T, self.Xd.T, U.T, th)).reshape(cb.n_disc, n).T \
            if cb.n_disc else None
        if cb.n_cont:
            p = np.vstack([self.Xd.T, U.T, th, np.full((1, n), t)])
            self.Xc = np.asarray(self.integrator(x0=self.Xc.T, p=p)["xf"]).reshape(cb.n_cont, n).T
        if xd_new is not None:
            self.Xd = xd_new


def step_generic(eng, steps: int, theta: np.ndarray, make_integrator):
    """Records (steps + 1, n_rec, R) of R runs with the modes ``theta`` (steps + 1, n_ch, R), or None (FMUs).

    ``make_integrator(batch)`` gives the one-step integrator of a :class:`~meshflight.components.context.BatchCompiled`
    (nonlinear continuous blocks, R runs of the batch).
    """
    if any(g.stepper is not None for g in eng.groups):
        return None
    R = theta.shape[2]
    batches = {id(g): _Batch(g, R, make_integrator) for g in eng.groups}
    ex = eng.exact
    exact = set(map(id, ex.groups)) if ex is not None else set()
    advancing = [batches[id(g)] for g in eng.groups if id(g) not in exact and (g.cb.n_cont or g.cb.n_disc)]
    sig = np.tile(eng.sig0, (R, 1))
    rec = np.zeros((steps + 1, len(eng.record_idx), R))
    h = eng.h
    for k in range(steps + 1):
        t = k * h
        th = theta[k].T                                  # (R, n_ch)
        for g in eng.passes:
            batches[id(g)].outputs(t, k, sig, th)
        rec[k] = sig[:, eng.record_idx].T
        if not np.isfinite(sig).all():
            r = int(np.flatnonzero(~np.isfinite(sig).all(axis=1))[0])
            name = next(n for n, sl in eng.port_slice.items() if not np.isfinite(sig[r, sl]).all())
            raise SimulationError(f"signal {name!r} became non-finite at t = {t:g} s in run {r}", file=eng.d.source,
                                  block=name.split(".")[0], port=name.split(".")[1])
        if k == steps:
            break
        if ex is not None:
            nxt = sig
            if ex.sources:
                nxt = sig.copy()
                for g in ex.sources:
                    batches[id(g)].outputs(t + h, k + 1, nxt, th)
            _advance_exact(ex, batches, sig, nxt, R)
        for b in advancing:
            b.advance(t, sig, th)
    return rec


def _advance_exact(ex, batches, sig, nxt, R: int) -> None:
    """:meth:`~meshflight.solvers._exact_lti.ExactLTI.advance` for R runs (rows)."""
    x = np.empty((R, ex.n))
    for g, idx in zip(ex.groups, ex.x_idx):
        x[:, idx] = batches[id(g)].Xc.reshape(R, -1)
    xn = x @ ex.Phi.T + ex.g_const
    if ex.z_idx.size:
        xn += sig[:, ex.z_idx] @ ex.Gz_held.T
    if ex.f_idx.size:
        r0 = sig[:, ex.f_idx]
        xn += r0 @ ex.Gf0.T + ((nxt[:, ex.f_idx] - r0) / ex.h) @ ex.Gf1.T
    for g, idx in zip(ex.groups, ex.x_idx):
        batches[id(g)].Xc = xn[:, idx].reshape(R * g.nb, g.cb.n_cont)
