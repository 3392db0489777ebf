"""Where the hover analysis of Chapter 6 holds: the rigid-body R-50 formation against its linear models (issue 16).

For a ``uav_mesh_*`` topology, four manoeuvres of the formation (the three of
issue 16 and the earth-axis version of the turn) are
co-simulated with :class:`~meshflight.components.uav_nonlinear.YamahaR50Nonlinear`
and compared with the linear predictions, the leader broadcast lost at
p = 0.2 (the same loss sequence in every run of a manoeuvre).  The rigid-body
vehicles are stepped by their batched RK4 (``integrator = "rk4"``, within 2e-8
of CVODES over a run) unless ``vehicle.integrator`` is given:

``hover``     the thesis' reference of Fig 6.6/6.7 (rest to a·3 ft/s in x over 1–6 s);
``straight``  a straight acceleration, rest to a·10 ft/s in x over 1–3 s;
``turn``      a coordinated 90° turn: the formation's frame turns at Ω(t), ramped to
              a·Ω₀ over 1–3 s with Ω₀ = (π/2)/28 s⁻¹ (90° at t = 30 s for a = 1), about a
              centre 100 ft to the leader's right (5.6 ft/s for a = 1);
``earth_turn`` the same heading change in earth axes while flying north at a·3 ft/s: the
              errors formed as Eqs 6.5–6.6 are written (earth axes), the leader's heading
              reference turning at a·Ω₀.

Predictions, each at the same amplitude a:

* the **linear co-simulation** — the same diagram with the hover model
  ``YamahaR50`` (for the turn it cannot represent the turning frame: it predicts no
  spacing error at all);
* the **rotating-frame linearization** (turn only): the MJLS of the nonlinear diagram
  at the hover trim with Ω as its input, run on the realised loss sequence;
* the **MJLS prediction** — the RMS envelope max_k √E e_k² of the spacing errors
  from the second moments of the hover MJLS (the turn: of the rotating-frame MJLS).

For each, the relative deviation of the worst follower's peak spacing error
(y and x components) from the nonlinear one, and the amplitude at which it
first exceeds 10 % (log-interpolated on the amplitude grid).
"""
from __future__ import annotations

import math
import os

import numpy as np

from meshflight.components.errors import AnalysisError, SimulationError
from meshflight.components.sources import PiecewiseLinear
from meshflight.solvers.cosim import simulate
from meshflight.solvers.linearize import linearize
from meshflight.solvers.trim import trim
from meshflight.solvers.uav_analysis import second_moments
from meshflight.topologies import load

T_FINAL = 30.0
LOSS = 0.2
TURN_RADIUS = 100.0                      # ft, centre of the turn to the leader's right
TURN_RATE = (math.pi / 2) / 28.0         # rad/s: 90° by t = 30 s after the 1–3 s ramp
MANOEUVRES = {
    "hover": {"reference.times": [0.0, 1.0, 6.0], "reference.values": [0.0, 0.0, 3.0],
              "reference.direction": [0.0, 1.0, 0.0, 0.0]},
    "straight": {"reference.times": [0.0, 1.0, 3.0], "reference.values": [0.0, 0.0, 10.0],
                 "reference.direction": [0.0, 1.0, 0.0, 0.0]},
    "turn": {},
    # the same 90° of heading in earth axes, flying north at 3 ft/s: the errors of Eqs 6.5–6.6 as written
    "earth_turn": {"reference.times": [0.0, 1.0, 3.0], "reference.values": [0.0, 0.0, 3.0],
                   "reference.direction": [0.0, 1.0, 0.0, TURN_RATE / 3.0]},
}
AMPLITUDES = (0.01, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
PARTING = 0.10


def _diagram(topology, manoeuvre: str, a: float, nonlinear: bool, overrides: dict):
    o = dict(overrides)
    o["vehicle.type"] = "YamahaR50Nonlinear" if nonlinear else "YamahaR50"
    if nonlinear:
        o.setdefault("vehicle.integrator", "rk4")     # batched fixed-step RK4: 2e-8 from CVODES, 3× faster
    else:
        o.pop("vehicle.integrator", None)
    if manoeuvre == "turn":
        o["reference.values"] = [0.0, 0.0, 0.0]
        if nonlinear:
            o["vehicle.frame_center"] = [0.0, TURN_RADIUS]
    else:
        spec = MANOEUVRES[manoeuvre]
        o["reference.times"] = spec["reference.times"]
        o["reference.values"] = [v * a for v in spec["reference.values"]]
        o["reference.direction"] = spec["reference.direction"]
    d = load(topology, overrides=o)
    if d.formation.pattern not in ("uav_mesh_leader", "uav_mesh_predecessor"):
        raise AnalysisError("--nonlinear-check needs a formation of R-50 helicopters (pattern uav_mesh_leader or "
                            "uav_mesh_predecessor)", file=d.source)
    if manoeuvre == "turn" and nonlinear:
        d.add(PiecewiseLinear("turn", times=[0.0, 1.0, 3.0], values=[0.0, 0.0, a * TURN_RATE], unit="rad/s"))
        for n, b in list(d.blocks.items()):
            if "frame_rate" in b.inputs:
                d.connect("turn.y", f"{n}.frame_rate")
    return d


def with_loss(topology, overrides: dict | None) -> dict:
    """The overrides with ``channel.p`` = :data:`LOSS` when the formation has a leader broadcast (and none is given)."""
    ov = dict(overrides or {})
    if load(topology, overrides=ov).channels:
        ov.setdefault("channel.p", LOSS)
    return ov


def _followers(d) -> list[str]:
    return [f["spacing_error"] for f in d.formation.followers]


def peak(r, refs) -> float:
    """Largest |e| over the followers' y and x spacing errors (ft)."""
    return float(max(np.abs(np.atleast_2d(r[ref])[:, :2]).max() for ref in refs))


def mjls_run(m, w: np.ndarray, modes: np.ndarray | None) -> np.ndarray:
    """z(k) of an MJLS from x(0) = 0 along a realised mode sequence (mode 0 when none)."""
    n = m.n_states
    x = np.zeros(n)
    z = np.zeros((len(w), m.n_outputs))
    for k in range(len(w)):
        j = int(modes[k]) if modes is not None else 0
        z[k] = m.C[j] @ x + m.D[j] @ w[k]
        x = m.A[j] @ x + m.B[j] @ w[k]
    return z


def _peak_z(z: np.ndarray) -> float:
    """Worst y/x component of the stacked 4-vectors [y x z ψ] of z."""
    return float(np.abs(z.reshape(len(z), -1, 4)[:, :, :2]).max())


def _linear_model(d, inputs, refs):
    op = trim(d)                          # the hover trim: certified equilibrium
    return linearize(d, inputs=inputs, outputs=refs, op=op), op.residual


def check_manoeuvre(topology, manoeuvre: str, overrides: dict | None = None, amplitudes=AMPLITUDES, *,
                    seed: int = 0, logdir: str | None = None, rms: bool = True) -> dict:
    """Peak spacing errors of the nonlinear formation against its linear predictions over ``amplitudes``.

    Returns
    -------
    dict
        ``rows`` (per amplitude: nonlinear peak, each prediction and its relative deviation,
        or ``status`` "diverged"), ``parting`` (amplitude of the first 10 % deviation per
        prediction, None if none on the grid), the nominal runs (``runs``) and the trims' residuals.
        ``rms=False`` leaves out the MJLS RMS envelope (its second moments cost seconds).
    """
    ov = with_loss(topology, overrides)
    base = _diagram(topology, manoeuvre, 1.0, True, ov)
    refs = _followers(base)
    steps = int(round(T_FINAL / base.sample_time))
    lin_r, m, res, preds = _predictions(topology, manoeuvre, ov, base, refs, seed, rms)
    rows, runs, levels = [], {}, {}
    for a in amplitudes:
        d = _diagram(topology, manoeuvre, a, True, ov)
        log = os.path.join(logdir, f"{manoeuvre}.mcap") if logdir and a == 1.0 else None
        try:
            r = simulate(d, T_FINAL, seed=seed, log=log, record=None if log else refs, progress=False)
        except (SimulationError, RuntimeError) as e:    # CVODES gives up on a diverging formation
            rows.append({"amplitude": a, "status": "diverged", "reason": str(e)[:200]})
            continue
        nl = peak(r, refs)
        row = {"amplitude": a, "status": "ok", "nonlinear": nl}
        for k, v in preds.items():
            if v is not None:
                row[k] = a * v
                row[f"{k} deviation"] = abs(nl - a * v) / nl if nl > 0 else math.inf
        rows.append(row)
        if a == 1.0:
            runs = {"nonlinear": r}
            if log:
                runs["log"] = log
            levels = levels_peaks(d, {"nonlinear": r, "linear": lin_r})
    runs["linear"] = lin_r
    return {"manoeuvre": manoeuvre, "rows": rows, "parting": {k: parting(rows, k) for k in preds},
            "trim_residual": res, "runs": runs, "followers": refs, "levels": levels,
            "loss_probability": ov.get("channel.p", 0.0), "mjls_states": m.n_states}


def _predictions(topology, manoeuvre, ov, base, refs, seed, rms):
    """The linear predictions of the peak at a = 1 (they scale with a): the hover model's run, the MJLS RMS,
    and for the turn the rotating-frame MJLS on the same loss sequence."""
    steps = int(round(T_FINAL / base.sample_time))
    lin_d = _diagram(topology, manoeuvre, 1.0, False, ov)
    lin_r = simulate(lin_d, T_FINAL, seed=seed, record=refs, progress=False)
    modes = next(iter(lin_r.modes.values())) if lin_r.modes else None
    tk = np.arange(steps + 1) * base.sample_time
    if manoeuvre == "turn":
        m, res = _linear_model(base, ["turn.y"], refs)
        w = np.interp(tk, [0.0, 1.0, 3.0], [0.0, 0.0, TURN_RATE]).reshape(-1, 1)
    else:
        m, res = _linear_model(lin_d, ["cmd.y"], refs)
        spec = MANOEUVRES[manoeuvre]
        w = np.outer(np.interp(tk, spec["reference.times"], spec["reference.values"]), spec["reference.direction"])
    preds = {"hover model": peak(lin_r, refs)}
    if rms and m.is_iid:
        ez2 = second_moments(m, w, steps)
        preds["MJLS RMS"] = float(np.sqrt(ez2.reshape(steps + 1, -1, 4)[:, :, :2].max()))
    if manoeuvre == "turn":
        preds["rotating-frame linearization"] = _peak_z(mjls_run(m, w, modes))
    return lin_r, m, res, preds


def levels_peaks(d, runs) -> dict:
    """Peak |e| (y, x) per level i + j − 2 of the mesh, rigid body and hover model (mesh stability: Fig 6.7)."""
    out: dict = {}
    for f in d.formation.followers:
        for key in ("nonlinear", "linear"):
            v = float(np.abs(np.atleast_2d(runs[key][f["spacing_error"]])[:, :2]).max())
            slot = out.setdefault(int(f["level"]), {"nonlinear": 0.0, "linear": 0.0})
            slot[key] = max(slot[key], v)
    return dict(sorted(out.items()))


def _table(t, times, values) -> float:
    return float(np.interp(t, times, values))


def parting(rows: list[dict], key: str) -> float | None:
    """Smallest amplitude at which ``key`` deviates from the nonlinear peak by 10 % (log-interpolated)."""
    prev = None
    for r in rows:
        dev = r.get(f"{key} deviation")
        if r["status"] != "ok":
            return r["amplitude"] if prev is None else prev[0]
        if dev is None:
            return None
        if dev >= PARTING:
            if prev is None or not math.isfinite(dev):
                return r["amplitude"]
            a0, d0 = prev
            f = (PARTING - d0) / (dev - d0)
            return float(math.exp(math.log(a0) + f * (math.log(r["amplitude"]) - math.log(a0))))
        prev = (r["amplitude"], dev)
    return None
