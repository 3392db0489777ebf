"""The co-simulation master's signal layout, batches of identical blocks and mode processes.

:class:`_Engine` lays out every signal of a built diagram, groups identical
blocks into batches (stepped groups of :mod:`._cosim_groups`, each evaluated
as one) in the step order of :mod:`._step_order` — the one the linearizer
reads too — draws the channels' modes and advances the states (the exact LTI
set as one system, :mod:`._exact_lti`).  :func:`meshflight.solvers.cosim.simulate`
drives it step by step; the sparse step (:mod:`._cosim_linear`) and the
ensembles (:mod:`.ensemble`, :mod:`._cosim_batch`) read its batches.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from meshflight.components.errors import SimulationError

from ._cosim_groups import _Group, make_group  # noqa: F401  (_Group: re-exported)
from ._exact_lti import ExactLTI
from ._step_order import METHODS, step_order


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
        if method not in METHODS:
            raise SimulationError(f"unknown co-simulation method {method!r} (auto, exact, blockwise)")
        order = step_order(d, method)       # the feedthrough passes and the exact set, as the linearizer reads them
        self.passes: list[_Group] = []
        self.groups: list[_Group] = []
        made: dict[tuple, _Group] = {}
        for key in order.passes:
            g = made.get(key)
            if g is None:
                g = made[key] = make_group([d.blocks[n] for n in key], self)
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

        self.exact = ExactLTI(self, [d.blocks[n] for n in order.exact]) if order.exact else None
        self.method = order.method
        skip = set(map(id, self.exact.groups)) if self.exact is not None else set()
        self.advancing = [g for g in self.groups if id(g) not in skip and g.advances]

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
