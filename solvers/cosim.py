"""The co-simulation master: fixed communication step, batched identical blocks.

At each communication step t_k = k·h the master

1. draws the mode θ_k of every channel from its Markov chain (seeded
   ``numpy.random.Generator``; θ_0 from the chain's initial distribution);
2. evaluates every output in direct-feedthrough order (Gauss–Seidel, level
   by level; the identical blocks of a level as one batch);
3. records the outputs (and writes them to the MCAP log);
4. advances the states to t_{k+1} with the inputs held over the step
   (zero-order hold): discrete states by their update, continuous states of
   affine (LTI) blocks exactly by the matrix exponential of the block, other
   continuous states with a casadi CVODES integrator.

When every batch is single-mode affine or a time source (no channels, no
FMUs, no nonlinear blocks), steps 2 and 4 are a few sparse matrix products
over all blocks at once (:mod:`._cosim_linear`), the same sums regrouped.

The linearizer (:mod:`meshflight.solvers.linearize`) uses exactly these
discretization and hold semantics, so an MJLS prediction and a Monte Carlo
co-simulation of the same diagram agree.
"""
from __future__ import annotations

import math
import time as _time
from typing import Any, Iterable

import casadi as ca
import numpy as np

from meshflight.components.discretize import zoh_matrices
from meshflight.components.errors import MeshflightError, SimulationError
from meshflight.components.limits import limits

from ._cosim_batch import step_generic
from ._cosim_linear import linear_step
from ._exact_lti import ExactLTI
from .interconnect import EXACT_STATE_LIMIT, is_lti_continuous
from .progress import Progress
from .simulation_result import SimulationResult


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


def simulate(diagram, t_final: float | None = None, *, seed: int | None = 0, log: str | None = None,
             record: Iterable[str] | None = None, theta: dict[str, Any] | None = None,
             progress: bool | None = None, method: str = "auto", runs: int | None = None,
             log_runs: Iterable[int] = (0,), executor: Any = None):
    """Co-simulate a diagram at its communication step (one run, or an ensemble of ``runs``).

    Parameters
    ----------
    diagram : Diagram
    t_final : float, optional
        Final time (s); defaults to the topology's ``t_final``, else 10 s.
    seed : int, optional
        Seed of the channel-loss generator (runs are deterministic for a seed).
    log : str, optional
        Path of an MCAP log written incrementally while the run goes.
    record : iterable of str, optional
        Signals to keep ("block.port"); default every output port.
    theta : dict, optional
        Prescribed mode sequences by channel name (arrays of length steps+1)
        instead of random draws; used to replay a realisation.
    progress : bool, optional
        Show a progress line on stderr (default: only for long runs on a terminal).
    method : {"auto", "exact", "blockwise"}
        ``exact`` advances the LTI continuous blocks as one system (exact at
        the sample instants, see :mod:`.interconnect`); ``blockwise`` advances
        each block alone with its inputs held (Gauss–Seidel, for very large
        diagrams); ``auto`` is exact up to
        :data:`~meshflight.solvers.interconnect.EXACT_STATE_LIMIT` states.
    runs : int, optional
        Step this many independent loss realizations as one batched run
        (:mod:`.ensemble`); run r is seeded with
        :func:`~meshflight.solvers.ensemble.run_seed` ``(seed, r)`` and is
        recoverable alone (``res.run(r)``).  ``seed`` None draws a fresh base seed.
    log_runs : iterable of int
        With ``runs`` and ``log``: the runs written to the log (topics ``run<r>/<signal>``)
        beside the ensemble statistics (``mean/<signal>``, ``std/<signal>``).
    executor : optional
        With ``runs``: step the runs in pieces on an executor
        (:func:`~meshflight.solvers.sweep.map_jobs`: ``"processes"``, an int, a
        ``concurrent.futures.Executor`` or a ``dask.distributed.Client``); same numbers as local.

    Returns
    -------
    SimulationResult, or EnsembleResult with ``runs``
    """
    if not hasattr(diagram, "build"):
        raise SimulationError(f"simulate needs a Diagram (from meshflight.load), got {type(diagram).__name__}")
    d = diagram.build()
    t_final = d.t_final if t_final is None else t_final
    if t_final is not None and (isinstance(t_final, bool) or not isinstance(t_final, (int, float, np.integer,
                                                                                      np.floating))):
        raise SimulationError(f"t_final must be a positive number, got {type(t_final).__name__} {t_final!r}"[:200],
                              file=d.source)
    try:
        t_final = 10.0 if t_final is None else float(t_final)
    except OverflowError:
        t_final = math.inf
    if not math.isfinite(t_final) or t_final <= 0:
        raise SimulationError(f"t_final must be a positive number, got {t_final}", file=d.source)
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise SimulationError(f"seed must be a whole number ≥ 0 (or None), got {seed!r}"[:200], file=d.source)
    if method not in ("auto", "exact", "blockwise"):
        raise SimulationError(f"method must be 'auto', 'exact' or 'blockwise', got {method!r}"[:200], file=d.source)
    if log is not None:
        from .mcaplog import check_log_path
        log = check_log_path(log)
    lim = limits()
    h = d.sample_time
    if t_final / h > lim.max_steps:
        raise SimulationError(f"t_final / sample_time = {t_final:g} / {h:g} s is {t_final / h:.3g} steps (limit "
                              f"max_steps = {lim.max_steps}; raise it with --max-steps or MESHFLIGHT_MAX_STEPS)",
                              file=d.source)
    if runs is not None:
        return _ensemble(diagram, d, t_final, seed, runs, record, method, log, log_runs, progress, executor, theta)
    eng = _Engine(d, record, method)
    h = eng.h
    steps = int(round(t_final / h))
    if steps < 1:
        raise SimulationError(f"t_final {t_final} is shorter than one step ({h})", file=d.source)
    rng = np.random.default_rng(seed)
    sig = eng.sig0.copy()
    nrec = len(eng.record_idx)
    if (steps + 1) * max(nrec, 1) > lim.max_values:
        raise SimulationError(f"{steps + 1} steps × {nrec} recorded signals is {(steps + 1) * nrec:.3g} values "
                              f"(limit max_values = {lim.max_values}, about {lim.max_values * 8 / 1e9:.1f} GB); "
                              "shorten t_final, record fewer signals, or raise MESHFLIGHT_MAX_VALUES", file=d.source)
    rec = np.empty((steps + 1, nrec))
    thetas = np.zeros((steps + 1, len(eng.channels)), np.intp)
    prescribed = None
    if theta:
        prescribed = np.zeros((steps + 1, len(eng.channels)), np.intp)
        for name, seq in theta.items():
            if name not in eng.channel_index:
                raise SimulationError(f"theta given for {name!r}, which is not a channel of the diagram",
                                      file=d.source, block=name)
            seq = _mode_sequence(seq, name, eng.channels[eng.channel_index[name]].n_modes, d.source)
            if seq.shape[0] < steps + 1:
                raise SimulationError(f"theta for {name!r} has {seq.shape[0]} entries, need {steps + 1}",
                                      file=d.source, block=name)
            prescribed[:, eng.channel_index[name]] = seq[:steps + 1]
        given = np.zeros(len(eng.channels), bool)
        given[[eng.channel_index[n] for n in theta]] = True
    writer = None
    if log:
        from .mcaplog import LogWriter
        writer = LogWriter(log, eng.record_names, {r: eng.units[r] for r in eng.record_names},
                           [b.name for b in eng.channels],
                           meta={"topology": d.source or d.name, "seed": seed, "sample_time": h,
                                 "formation": _formation_dict(d)})
        writer.set_sizes([eng.port_slice[r].stop - eng.port_slice[r].start for r in eng.record_names])
    bar = None
    try:
        for g in eng.groups:
            g.tabulate(h, steps + 2)
        plan = linear_step(eng, steps)      # all-affine diagrams: a few sparse products per step
        th = eng.draw_initial(rng) if eng.channels else np.zeros(0, np.intp)
        bar = Progress("co-simulating", steps, enabled=progress)
        for k in range(steps + 1):
            t = k * h
            if eng.channels:
                if prescribed is not None:
                    th = np.where(given, prescribed[k], th)
                thetas[k] = th
            if plan is None:
                eng.evaluate_outputs(t, sig, th)
                rec[k] = sig[eng.record_idx]
                finite = np.isfinite(sig).all()
            else:
                if eng.channels:
                    plan.set_modes(th)
                out = plan.outputs(k)
                rec[k] = out if out.ndim == 1 else out[:, 0]
                finite = plan.finite()
                if not finite:
                    sig = plan.signals().reshape(-1)
            if not finite:
                bad = _first_nonfinite(eng, sig)
                hint = ("; the exact method advances the LTI blocks as one system, so the signal named may not be "
                        "the cause: --method blockwise names the block that diverges first"
                        if eng.method == "exact" else "")
                raise SimulationError(f"signal {bad!r} became non-finite at t = {t:g} s{hint}", file=d.source,
                                      block=bad.split(".")[0], port=bad.split(".")[1])
            if writer is not None:
                writer.write_step(t, rec[k], thetas[k])
            if k == steps:
                break
            if plan is not None:
                plan.advance()
            else:
                eng.advance(t, sig, th)
            if eng.channels:
                th = eng.draw_next(th, rng)
            bar.update(k + 1)
    except KeyboardInterrupt:  # SIGINT (and SIGTERM/SIGHUP from the CLI): keep the log, finalized
        if writer is not None:
            writer.commit()
            writer = None
        raise
    except BaseException:      # a failed run leaves no log behind
        if writer is not None:
            writer.abort()
            writer = None
        raise
    finally:
        if bar is not None:
            bar.close()
    if writer is not None:
        writer.commit()
    time = np.arange(steps + 1) * h
    signals, j = {}, 0
    for r in eng.record_names:
        sl = eng.port_slice[r]
        n = sl.stop - sl.start
        signals[r] = rec[:, j] if n == 1 else rec[:, j:j + n]
        j += n
    modes = {b.name: thetas[:, i].copy() for i, b in enumerate(eng.channels)}
    return SimulationResult(time, signals, modes, {r: eng.units[r] for r in eng.record_names},
                            {"topology": d.source or d.name, "seed": seed, "sample_time": h, "t_final": steps * h,
                             "method": eng.method,
                             "formation": _formation_dict(d)})


def _ensemble(diagram, d, t_final, seed, runs, record, method, log, log_runs, progress, executor, theta):
    """``simulate(..., runs=R)``: the R runs batched (:mod:`.ensemble`), in pieces on an executor if given."""
    from . import ensemble as ens
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise SimulationError(f"runs must be a whole number ≥ 1, got {runs!r}"[:200], file=d.source)
    if theta:
        raise SimulationError("theta (prescribed modes) and runs exclude each other: an ensemble draws its modes",
                              file=d.source)
    runs = int(runs)
    log_runs = sorted({int(r) for r in log_runs if 0 <= int(r) < runs}) if log else []
    base = int(np.random.SeedSequence().generate_state(1)[0]) if seed is None else int(seed)
    seeds = [ens.run_seed(base, r) for r in range(runs)]
    eng = _Engine(d, record, method)
    steps = int(round(t_final / eng.h))
    if steps < 1:
        raise SimulationError(f"t_final {t_final} is shorter than one step ({eng.h})", file=d.source)
    nval = (steps + 1) * max(len(eng.record_idx), 1) * runs
    if nval > limits().max_values:
        raise SimulationError(f"{runs} runs × {steps + 1} steps × {len(eng.record_idx)} recorded values is "
                              f"{nval:.3g} values (limit max_values = {limits().max_values}); record fewer signals "
                              "(record=[...]), run fewer or shorter runs, or raise MESHFLIGHT_MAX_VALUES",
                              file=d.source)
    job = (d, t_final, record, method)
    if executor is not None:
        from .executors import map_jobs
        pieces = [list(c) for c in np.array_split(np.array(seeds, dtype=object), min(runs, 64)) if len(c)]
        parts = map_jobs(_ensemble_piece, [job + (p,) for p in pieces], executor)
        path = parts[0][3]
        parts = [p[:3] for p in parts]
    else:
        seeds_, rec, modes, path = _ensemble_piece(job + (seeds,), eng=eng, progress=progress)
        parts = [(seeds_, rec, modes)]
    time = np.arange(steps + 1) * eng.h
    sizes = [eng.port_slice[r].stop - eng.port_slice[r].start for r in eng.record_names]
    meta = {"topology": d.source or d.name, "seed": seed if seed is None else int(seed), "base_seed": base,
            "runs": runs, "sample_time": eng.h, "t_final": steps * eng.h, "method": eng.method,
            "batched": path != "run by run", "path": path, "formation": _formation_dict(d)}
    res = ens.assemble(time, parts, eng.record_names, sizes, [b.name for b in eng.channels],
                       {r: eng.units[r] for r in eng.record_names}, meta)
    if log:
        from .mcaplog import write_ensemble_log
        write_ensemble_log(log, res, log_runs)
    return res


def _ensemble_piece(job, eng=None, progress=None):
    """Runs of one piece of an ensemble: ``(seeds, records, modes, batched)`` (picklable for executors)."""
    from . import ensemble as ens
    d, t_final, record, method, seeds = job
    eng = _Engine(d, record, method) if eng is None else eng
    steps = int(round(t_final / eng.h))
    for g in eng.groups:
        g.tabulate(eng.h, steps + 2)
    out = ens.step_batched(eng, steps, seeds, progress)
    if out is not None:
        return seeds, out[0], out[1], "sparse"
    theta = ens.draw_modes(eng, steps, seeds)
    rec = step_generic(eng, steps, theta, lambda cb: _integrator(cb, eng.h))
    if rec is not None:
        return seeds, rec, theta, "generic"
    # FMUs step themselves: realization by realization, the same seeds and the same numbers
    one = [simulate(d, t_final, seed=s, record=record, method=method) for s in seeds]
    rec = np.stack([np.column_stack([np.reshape(r.signals[n], (r.steps + 1, -1)) for n in eng.record_names])
                    if eng.record_names else np.zeros((r.steps + 1, 0)) for r in one], axis=2)
    modes = np.stack([np.column_stack([r.modes[b.name] for b in eng.channels]) if eng.channels
                      else np.zeros((steps + 1, 0)) for r in one], axis=2).astype(np.int8)
    return seeds, rec, modes, "run by run"


def _mode_sequence(seq: Any, name: str, n_modes: int, source: str | None) -> np.ndarray:
    """A prescribed mode sequence: whole numbers in 0 … n_modes − 1 (0.7 or 5 is an error, not truncated)."""
    try:
        arr = np.asarray(seq, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SimulationError(f"theta for {name!r} must be a sequence of mode numbers", file=source,
                              block=name) from None
    if arr.ndim != 1 or arr.size == 0:
        raise SimulationError(f"theta for {name!r} must be a flat sequence of mode numbers, got shape {arr.shape}",
                              file=source, block=name)
    bad = ~np.isfinite(arr) | (arr != np.round(arr)) | (arr < 0) | (arr > n_modes - 1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise SimulationError(f"theta for {name!r}: entry {k} is {float(arr[k])!r}; modes of this channel are the whole "
                              f"numbers 0 … {n_modes - 1}", file=source, block=name)
    return arr.astype(np.intp)


def _first_nonfinite(eng: _Engine, sig: np.ndarray) -> str:
    for name, sl in eng.port_slice.items():
        if not np.all(np.isfinite(sig[sl])):
            return name
    return "?.?"


def _formation_dict(d) -> dict:
    f = d.formation
    return {"kind": f.kind, "pattern": f.pattern, "leader": f.leader, "followers": f.followers, "info": f.info}
