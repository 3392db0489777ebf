"""Monte Carlo ensembles: R loss realizations of one diagram stepped as one batched run.

``simulate(d, t_final, seed=s, runs=R)`` (:func:`meshflight.solvers.cosim.simulate`)
gives an :class:`EnsembleResult`.  Run r draws its channel modes from its own
generator, ``numpy.random.default_rng(run_seed(s, r))``, exactly as a single
``simulate(d, t_final, seed=run_seed(s, r))`` does, so every realization can be
recovered alone: ``res.run(r)`` equals that single run bit for bit (the
batched step evaluates each run's column with the same sums in the same order,
:mod:`._cosim_linear`).

The modes do not depend on the state, so all R mode sequences are drawn
before stepping; the states of the R runs are the columns of one matrix and
each communication step is a few sparse products for all of them
(``meta["path"] == "sparse"``).  Diagrams the sparse step cannot take
(nonlinear blocks, an exact LTI set of more than 200 states) take the generic
step with an ensemble axis, every batch of identical blocks R times as large
(:mod:`._cosim_batch`, ``"generic"``; a run then equals its single run to
rounding, not bit for bit); diagrams with FMUs run realization by realization
(``"run by run"``, ``meta["batched"]`` False), with the same seeds and results.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from meshflight.components.errors import SimulationError

from ._cosim_linear import linear_step
from .progress import Progress
from .simulation_result import SimulationResult


def run_seed(seed: int, r: int) -> int:
    """The seed of realization ``r`` of an ensemble seeded with ``seed``.

    The r-th child of ``numpy.random.SeedSequence(seed)`` (its ``spawn_key``
    is ``(r,)``), turned into one 64-bit integer: ``simulate(d, seed=run_seed(s, r))``
    is realization r of ``simulate(d, seed=s, runs=R)`` for every R > r.
    """
    child = np.random.SeedSequence(int(seed), spawn_key=(int(r),))
    lo, hi = (int(x) for x in child.generate_state(2, np.uint32))
    return (hi << 32) | lo


def draw_modes(eng, steps: int, seeds: list[int]) -> np.ndarray:
    """Mode sequences θ(k) of every channel for each run: shape (steps + 1, n_channels, R).

    Run r draws ``default_rng(seeds[r]).random(n_channels)`` at k = 0 and
    after every step, as :func:`~meshflight.solvers.cosim.simulate` does; one
    call ``random((steps + 1, n_channels))`` yields the same numbers in the same order.
    """
    nch, R = len(eng.channels), len(seeds)
    if not nch:
        return np.zeros((steps + 1, 0, R), np.int8)
    U = np.zeros((R, steps + 1, nch))
    for r, s in enumerate(seeds):
        np.random.default_rng(s).random(out=U[r])
    th = np.empty((steps + 1, nch, R), np.int8)
    cur = (U[:, 0, :, None] >= eng.cum0[None]).sum(axis=2)                              # (R, nch)
    th[0] = cur.T
    ch = np.arange(nch)[None, :]
    for k in range(1, steps + 1):
        cur = (U[:, k, :, None] >= eng.cumP[ch, cur]).sum(axis=2)
        th[k] = cur.T
    return th


def step_batched(eng, steps: int, seeds: list[int], progress: bool | None = None):
    """Step the runs of ``seeds`` together; ``(records (steps+1, n_rec, R), modes)`` or None.

    None when the diagram is not one the batched linear step takes (see the module docstring).
    """
    R = len(seeds)
    plan = linear_step(eng, steps, runs=R)
    if plan is None:
        return None
    theta = draw_modes(eng, steps, seeds)
    rec = np.zeros((steps + 1, len(eng.record_idx), R))     # zeros, not empty: 10× faster first writes here
    bar = Progress(f"co-simulating {R} runs", steps, enabled=progress)
    try:
        for k in range(steps + 1):
            if eng.channels:
                plan.set_modes(theta[k])
            rec[k] = plan.outputs(k)
            if not plan.finite():
                sig = plan.signals()
                bad_run = int(np.flatnonzero(~np.isfinite(sig).all(axis=0))[0])
                name = next(n for n, sl in eng.port_slice.items() if not np.isfinite(sig[sl, bad_run]).all())
                raise SimulationError(f"signal {name!r} became non-finite at t = {k * eng.h:g} s in run {bad_run} "
                                      f"(seed {seeds[bad_run]})", file=eng.d.source, block=name.split(".")[0],
                                      port=name.split(".")[1])
            if k < steps:
                plan.advance()
                bar.update(k + 1)
    finally:
        bar.close()
    return rec, theta


@dataclass
class EnsembleResult:
    """R co-simulations of one diagram: every recorded signal of every run, and the statistics.

    Attributes
    ----------
    time : ndarray, shape (n,)
    records : ndarray, shape (n, n_values, R)
        The recorded values of every run, signals laid out as :attr:`names` (ports of size > 1 take
        several columns).
    modes : ndarray of int8, shape (n, n_channels, R)
        Realised mode sequence θ(k) of every channel in every run.
    names : list of str
        Recorded signals ``"block.port"``.
    sizes : list of int
        Width of each recorded signal.
    channels : list of str
    seeds : list of int
        The seed of each run (:func:`run_seed`).
    units : dict of str to str
    meta : dict
        Settings (seed, runs, step, topology, method, ``batched``) and the formation.
    """

    time: np.ndarray
    records: np.ndarray
    modes: np.ndarray
    names: list[str]
    sizes: list[int]
    channels: list[str]
    seeds: list[int]
    units: dict[str, str] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def runs(self) -> int:
        """Number of realizations R."""
        return len(self.seeds)

    @property
    def steps(self) -> int:
        return len(self.time) - 1

    def _cols(self, name: str) -> slice:
        if name not in self.names:
            raise KeyError(f"no signal {name!r} in this ensemble (e.g. {', '.join(self.names[:5])} …)")
        j = self.names.index(name)
        start = int(sum(self.sizes[:j]))
        return slice(start, start + self.sizes[j])

    def samples(self, name: str) -> np.ndarray:
        """Every run's values of one signal: shape (R, n) for a scalar port, (R, n, size) otherwise."""
        x = np.moveaxis(self.records[:, self._cols(name), :], 2, 0)
        return x[:, :, 0] if x.shape[2] == 1 else x

    def mean(self, name: str) -> np.ndarray:
        """Ensemble mean over the runs, shape (n,) or (n, size)."""
        return self.samples(name).mean(axis=0)

    def std(self, name: str) -> np.ndarray:
        """Ensemble standard deviation over the runs (ddof = 1; 0 for a single run)."""
        return self.samples(name).std(axis=0, ddof=1) if self.runs > 1 else np.zeros_like(self.mean(name))

    def second_moment(self, name: str) -> np.ndarray:
        """Ensemble mean of the square, E[s(k)²] estimated over the runs."""
        return (self.samples(name) ** 2).mean(axis=0)

    def run(self, r: int) -> SimulationResult:
        """Realization ``r`` alone, as :func:`~meshflight.solvers.cosim.simulate` with ``seed=seeds[r]`` gives it."""
        if not isinstance(r, (int, np.integer)) or not 0 <= r < self.runs:
            raise SimulationError(f"run {r!r} is not one of the {self.runs} runs of this ensemble")
        signals = {}
        for n in self.names:
            x = self.records[:, self._cols(n), r]
            signals[n] = x[:, 0].copy() if x.shape[1] == 1 else x.copy()
        modes = {c: self.modes[:, i, r].astype(np.intp) for i, c in enumerate(self.channels)}
        meta = {k: v for k, v in self.meta.items() if k not in ("runs", "batched", "path", "base_seed")}
        meta["seed"] = self.seeds[r]
        return SimulationResult(self.time.copy(), signals, modes, dict(self.units), meta)


def assemble(time, parts, names, sizes, channels, units, meta) -> EnsembleResult:
    """One :class:`EnsembleResult` from pieces ``(seeds, records, modes)`` in run order."""
    seeds = [s for p in parts for s in p[0]]
    if len(parts) == 1:
        rec, modes = parts[0][1], parts[0][2]
    else:
        rec = np.concatenate([p[1] for p in parts], axis=2)
        modes = np.concatenate([p[2] for p in parts], axis=2)
    return EnsembleResult(time, rec, modes, list(names), list(sizes), list(channels), seeds, units, meta)
