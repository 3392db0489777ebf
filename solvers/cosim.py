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

import numpy as np

from meshflight.components.discretize import zoh_matrices  # noqa: F401  (benchmarks import it from here)
from meshflight.components.errors import MeshflightError, SimulationError
from meshflight.components.limits import limits

from ._cosim_batch import step_generic
from ._cosim_engine import _Engine, _Group  # noqa: F401  (re-exported: linearize, tests)
from ._cosim_linear import linear_step
from .progress import Progress
from .simulation_result import SimulationResult


def simulate(diagram, t_final: float | None = None, *, seed: int | None = 0, log: str | None = None,
             record: Iterable[str] | None = None, theta: dict[str, Any] | None = None,
             progress: bool | None = None, method: str = "auto", runs: int | None = None,
             log_runs: Iterable[int] = (0,), executor: Any = None, params=None):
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
    params : ParameterContext, optional
        Evaluate the blocks at these values (:meth:`Diagram.in_context
        <meshflight.topologies.diagram.Diagram.in_context>`: no rebuilt block, no compile).

    Returns
    -------
    SimulationResult, or EnsembleResult with ``runs``
    """
    d, t_final, log = _checked_arguments(diagram, t_final, seed, method, log, params)
    if runs is not None:
        return _ensemble(diagram, d, t_final, seed, runs, record, method, log, log_runs, progress, executor, theta)
    eng = _Engine(d, record, method)
    steps, rec, thetas = _buffers(eng, t_final, d)
    prescribed = _prescribed_modes(eng, theta, steps, d) if theta else None
    writer = _open_log(log, eng, d, seed) if log else None
    bar = None
    try:
        bar = Progress("co-simulating", steps, enabled=progress)
        _step_all(eng, d, steps, np.random.default_rng(seed), prescribed, rec, thetas, writer, bar)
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
    return _result(eng, d, rec, thetas, steps, seed)


def _checked_arguments(diagram, t_final, seed, method, log, params=None):
    """The built diagram (at ``params``' values), t_final (s) and log path of a :func:`simulate` call;
    SimulationError if unusable."""
    if not hasattr(diagram, "build"):
        raise SimulationError(f"simulate needs a Diagram (from meshflight.load), got {type(diagram).__name__}")
    d = diagram.build() if params is None else diagram.in_context(params)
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
    return d, t_final, log


def _buffers(eng: _Engine, t_final: float, d):
    """Number of steps and the empty records (steps+1 × recorded values, steps+1 × channels) of one run."""
    steps = int(round(t_final / eng.h))
    if steps < 1:
        raise SimulationError(f"t_final {t_final} is shorter than one step ({eng.h})", file=d.source)
    nrec = len(eng.record_idx)
    lim = limits()
    if (steps + 1) * max(nrec, 1) > lim.max_values:
        raise SimulationError(f"{steps + 1} steps × {nrec} recorded signals is {(steps + 1) * nrec:.3g} values "
                              f"(limit max_values = {lim.max_values}, about {lim.max_values * 8 / 1e9:.1f} GB); "
                              "shorten t_final, record fewer signals, or raise MESHFLIGHT_MAX_VALUES", file=d.source)
    return steps, np.empty((steps + 1, nrec)), np.zeros((steps + 1, len(eng.channels)), np.intp)


def _open_log(log: str, eng: _Engine, d, seed):
    """The MCAP writer of one run: every recorded signal and the channels' modes, step by step."""
    from .mcaplog import LogWriter
    writer = LogWriter(log, eng.record_names, {r: eng.units[r] for r in eng.record_names},
                       [b.name for b in eng.channels],
                       meta={"topology": d.source or d.name, "seed": seed, "sample_time": eng.h,
                             "formation": _formation_dict(d)})
    writer.set_sizes([eng.port_slice[r].stop - eng.port_slice[r].start for r in eng.record_names])
    return writer


def _prescribed_modes(eng: _Engine, theta: dict, steps: int, d):
    """The replayed mode sequences: (steps+1 × channels array, mask of the channels given)."""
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
    return prescribed, given


def _step_all(eng: _Engine, d, steps: int, rng, prescribed, rec, thetas, writer, bar) -> None:
    """Steps 1–4 of the module docstring for k = 0 … steps, filling ``rec`` and ``thetas`` in place."""
    h = eng.h
    sig = eng.sig0.copy()
    for g in eng.groups:
        g.tabulate(h, steps + 2)
    plan = linear_step(eng, steps)      # all-affine diagrams: a few sparse products per step
    if plan is None and writer is None and not eng.channels:
        done = _whole_run(eng, steps, sig, rec, bar)
        if done is not None:
            if done <= steps:
                _raise_nonfinite(eng, sig, (done - 1) * h, d)
            return
    th = eng.draw_initial(rng) if eng.channels else np.zeros(0, np.intp)
    for k in range(steps + 1):
        t = k * h
        if eng.channels:
            if prescribed is not None:
                th = np.where(prescribed[1], prescribed[0][k], th)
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
            _raise_nonfinite(eng, sig, t, d)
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


def _whole_run(eng: _Engine, steps: int, sig: np.ndarray, rec: np.ndarray, bar) -> int | None:
    """Rows recorded when every batch is a black-box stepper that runs the whole loop itself (FMU groups:
    meshflight.fmus._fastrun, the same calls in the same order), else None (step here)."""
    steppers = [g.stepper for g in eng.groups]
    if not steppers or any(s is None for s in steppers) or eng.exact is not None:
        return None
    # SteppedGroup.run_whole: declines (None) unless the group can drive every batch itself
    return steppers[0].run_whole([g.stepper for g in eng.passes], [g.stepper for g in eng.advancing], sig, steps,
                                 rec, eng.record_idx, bar.update)


def _raise_nonfinite(eng: _Engine, sig: np.ndarray, t: float, d) -> None:
    """SimulationError naming the first non-finite signal at time ``t``."""
    bad = _first_nonfinite(eng, sig)
    hint = ("; the exact method advances the LTI blocks as one system, so the signal named may not be "
            "the cause: --method blockwise names the block that diverges first"
            if eng.method == "exact" else "")
    raise SimulationError(f"signal {bad!r} became non-finite at t = {t:g} s{hint}", file=d.source,
                          block=bad.split(".")[0], port=bad.split(".")[1])


def _result(eng: _Engine, d, rec: np.ndarray, thetas: np.ndarray, steps: int, seed) -> SimulationResult:
    """The recorded columns as signals by name, the modes by channel, units and metadata."""
    h = eng.h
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
    rec = step_generic(eng, steps, theta, lambda batch: batch.integrator(eng.h))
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
