"""The co-simulation master's signal layout, batches of identical blocks and mode processes.

:class:`_Engine` lays out every signal of a built diagram, groups identical
blocks into batches (:class:`_Group`, evaluated as one), draws the channels'
modes and advances the states (the exact LTI set as one system,
:mod:`._exact_lti`).  :func:`meshflight.solvers.cosim.simulate` drives it step
by step; the sparse step (:mod:`._cosim_linear`) and the ensembles
(:mod:`.ensemble`, :mod:`._cosim_batch`) read its batches.
"""
from __future__ import annotations

from typing import Iterable

import casadi as ca
import numpy as np

from meshflight.components.discretize import zoh_matrices
from meshflight.components.errors import SimulationError

from ._exact_lti import ExactLTI
from .interconnect import EXACT_STATE_LIMIT, is_lti_continuous


class _Group:
    """Identical blocks evaluated as one batch."""

    def __init__(self, blocks, engine: "_Engine"):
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
        h = engine.h
        # black-box blocks (FMUs) step themselves: numeric_group(blocks, h, in_idx, out_idx) returns
        # an object with outputs(t, sig, theta) and advance(t, sig, theta)
        make = getattr(blocks[0], "numeric_group", None)
        self.stepper = make(blocks, h, self.in_idx, self.out_idx) if make is not None else None
        self.affine = False
        if self.stepper is not None:
            return
        self.affine = cb.is_affine and not cb.time_varying
        self.const_out = cb.is_affine and cb.time_varying and cb.n_cont == 0 and cb.n_disc == 0 and cb.n_u == 0
        if self.affine:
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
        else:
            self.out_map = cb.out_fn.map(nb)
            self.upd_map = cb.update_fn.map(nb)
            if cb.n_cont:
                self.integrator = _integrator(cb, h).map(nb)

    # -- evaluation ------------------------------------------------------------
    def _affine_eval(self, fn, theta):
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

    def tabulate(self, h: float, n: int) -> None:
        """Evaluate a pure time source on the whole grid t_k = k h, k < n, once (casadi calls are costly)."""
        cb = self.cb
        if self.stepper is not None or not (cb.time_varying and cb.n_u == 0 and cb.n_cont == 0
                                             and cb.n_disc == 0 and self.n_modes == 1):
            return
        tk = (np.arange(n) * h).reshape(1, -1)
        vals = np.asarray(cb.out_fn.map(n)(tk, np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, n)),
                                           np.zeros((1, n))), float).reshape(cb.n_y, n).T
        self.table, self.h = vals, h

    def outputs(self, t, sig, theta):
        if self.stepper is not None:
            return self.stepper.outputs(t, sig, theta)
        if self.cb.n_y == 0:
            return
        table = getattr(self, "table", None)
        if table is not None:
            k = int(round(t / self.h))
            if k < table.shape[0]:
                sig[self.out_idx] = table[k]
                return
        if self.affine:
            U = sig[self.in_idx]

            def f(M):
                Y = M["y0"] + U @ M["DT"] if self.cb.n_u else np.broadcast_to(M["y0"], (self.nb, self.cb.n_y)).copy()
                if self.cb.n_cont:
                    Y = Y + self.Xc @ M["CcT"]
                if self.cb.n_disc:
                    Y = Y + self.Xd @ M["CdT"]
                return Y
            sig[self.out_idx] = self._affine_eval(f, theta)
        else:
            U = sig[self.in_idx]
            th = theta[self.theta_idx] if self.theta_idx is not None else np.zeros(self.nb)
            Y = np.asarray(self.out_map(t, self.Xc.T, self.Xd.T, U.T, th.reshape(1, -1)))
            sig[self.out_idx] = Y.reshape(self.cb.n_y, self.nb).T

    def advance(self, t, sig, theta):
        if self.stepper is not None:
            return self.stepper.advance(t, sig, theta)
        cb = self.cb
        if not (cb.n_cont or cb.n_disc):
            return
        U = sig[self.in_idx]
        if self.affine:
            if cb.n_disc:
                def fd(M):
                    X = M["d0"] + self.Xd @ M["AddT"]
                    if cb.n_u:
                        X = X + U @ M["BdT"]
                    if cb.n_cont:
                        X = X + self.Xc @ M["AdcT"]
                    return X
                xd_new = self._affine_eval(fd, theta)
            if cb.n_cont:
                def fc(M):
                    X = M["g0"] + self.Xc @ M["PhiT"]
                    if cb.n_u:
                        X = X + U @ M["GuT"]
                    if cb.n_disc:
                        X = X + self.Xd @ M["GdT"]
                    return X
                self.Xc = self._affine_eval(fc, theta)
            if cb.n_disc:
                self.Xd = xd_new
        else:
            th = (theta[self.theta_idx] if self.theta_idx is not None else np.zeros(self.nb)).reshape(1, -1)
            if cb.n_disc:
                xd_new = np.asarray(self.upd_map(t, self.Xc.T, self.Xd.T, U.T, th)).reshape(cb.n_disc, self.nb).T
            if cb.n_cont:
                p = np.vstack([self.Xd.T, U.T, th, np.full((1, self.nb), t)])
                res = self.integrator(x0=self.Xc.T, p=p)
                self.Xc = np.asarray(res["xf"]).reshape(cb.n_cont, self.nb).T
            if cb.n_disc:
                self.Xd = xd_new


def _integrator(cb, h: float) -> ca.Function:
    """CVODES over one communication step with xd, u, θ held; t0 passed as a parameter."""
    xc = ca.SX.sym("xc", cb.n_cont)
    p = ca.SX.sym("p", cb.n_disc + cb.n_u + 2)
    tau = ca.SX.sym("tau")
    xd, u = p[:cb.n_disc], p[cb.n_disc:cb.n_disc + cb.n_u]
    th, t0 = p[cb.n_disc + cb.n_u], p[cb.n_disc + cb.n_u + 1]
    ode = cb.deriv_fn(t0 + tau, xc, xd, u, th)
    dae = {"x": xc, "p": p, "t": tau, "ode": ode}
    return ca.integrator("step", "cvodes", dae, 0.0, h, {"abstol": 1e-10, "reltol": 1e-10})


class _Engine:
    """Signal layout, batches and mode processes of one diagram."""

    def __init__(self, diagram, record: Iterable[str] | None = None, method: str = "auto"):
        d = diagram.build()
        self.d = d
        self.h = d.sample_time
        self.out_offset: dict[str, int] = {}
        self.port_slice: dict[str, slice] = {}
        self.units: dict[str, str] = {}
        k = 0
        for n, b in d.blocks.items():
            self.out_offset[n] = k
            for pn, p in b.outputs.items():
                self.port_slice[f"{n}.{pn}"] = slice(k, k + p.size)
                self.units[f"{n}.{pn}"] = p.unit
                k += p.size
        consts: dict[float, int] = {}
        self.in_index: dict[tuple[str, int], int] = {}
        for n, b in d.blocks.items():
            j = 0
            for pn, p in b.inputs.items():
                src = d.connections.get((n, pn))
                for c in range(p.size):
                    if src is None:
                        if p.default not in consts:
                            consts[p.default] = k + len(consts)
                        self.in_index[(n, j)] = consts[p.default]
                    else:
                        self.in_index[(n, j)] = self.port_slice[f"{src[0]}.{src[1]}"].start + c
                    j += 1
        self.n_sig = k + len(consts)
        self.sig0 = np.zeros(self.n_sig)
        for val, idx in consts.items():
            self.sig0[idx] = val
        self.channels = d.channels
        self.channel_index = {b.name: i for i, b in enumerate(self.channels)}
        self.passes: list[_Group] = []
        self.groups: list[_Group] = []
        made: dict[tuple, _Group] = {}
        for level in d.levels:
            for names in level:
                by_sig: dict[tuple, list] = {}
                for n in names:
                    by_sig.setdefault(d.blocks[n].signature(), []).append(d.blocks[n])
                for sig_key, blocks in by_sig.items():
                    key = tuple(b.name for b in blocks)
                    g = made.get(key)
                    if g is None:
                        g = made[key] = _Group(blocks, self)
                        self.groups.append(g)
                    self.passes.append(g)
        names = list(self.port_slice) if record is None else list(record)
        bad = [r for r in names if r not in self.port_slice]
        if bad:
            raise SimulationError(f"cannot record {bad[0]!r}: no such output port", file=d.source)
        self.record_names = names
        self.record_idx = np.concatenate([np.arange(self.port_slice[r].start, self.port_slice[r].stop)
                                          for r in names]) if names else np.zeros(0, np.intp)
        if self.channels:
            M = max(b.n_modes for b in self.channels)
            self.cumP = np.ones((len(self.channels), M, M))
            self.pi0 = np.zeros((len(self.channels), M))
            for i, b in enumerate(self.channels):
                P = b.mode_transition()
                nm = P.shape[0]
                self.cumP[i, :nm, :nm] = np.cumsum(P, axis=1)
                self.cumP[i, :nm, nm - 1] = 1.0
                self.pi0[i, :nm] = b.initial_mode_distribution()
            self.cum0 = np.cumsum(self.pi0, axis=1)
            self.cum0[:, -1] = 1.0

        self.exact = None
        if method not in ("auto", "exact", "blockwise"):
            raise SimulationError(f"unknown co-simulation method {method!r} (auto, exact, blockwise)")
        lti = [b for b in d.blocks.values() if is_lti_continuous(b)]
        n_lti = sum(b.n_cont for b in lti)
        if n_lti and (method == "exact" or (method == "auto" and n_lti <= EXACT_STATE_LIMIT)):
            self.exact = ExactLTI(self, lti)
        self.method = "exact" if self.exact is not None else "blockwise"
        skip = set(map(id, self.exact.groups)) if self.exact is not None else set()
        self.advancing = [g for g in self.groups
                          if id(g) not in skip and (g.cb.n_cont or g.cb.n_disc or g.stepper is not None)]

    def draw_initial(self, rng) -> np.ndarray:
        if not self.channels:
            return np.zeros(0, np.intp)
        r = rng.random(len(self.channels))
        return (r[:, None] >= self.cum0).sum(axis=1).astype(np.intp)

    def draw_next(self, theta, rng) -> np.ndarray:
        r = rng.random(len(self.channels))
        rows = self.cumP[np.arange(len(self.channels)), theta]
        return (r[:, None] >= rows).sum(axis=1).astype(np.intp)

    def evaluate_outputs(self, t, sig, theta):
        for g in self.passes:
            g.outputs(t, sig, theta)

    def advance(self, t, sig, theta):
        """States from t to t + h with the signals of t held (sources first-order held by the exact set)."""
        if self.exact is not None:
            nxt = sig
            if self.exact.sources:
                nxt = sig.copy()
                for g in self.exact.sources:
                    g.outputs(t + self.h, nxt, theta)
            self.exact.advance(t, sig, nxt)
        for g in self.advancing:
            g.advance(t, sig, theta)
