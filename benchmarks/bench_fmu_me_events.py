"""Model-exchange FMUs with event indicators: the compiled integrator against the scipy path, in one run.

The bouncing ball of tests/resources/fmi_events (FMI 2 and FMI 3 ME, built with gcc like the tests),
stepped as one instance at H = 10 ms over 3 s (300 communication steps, 6 impacts), through the compiled
integrator (fmus/fastme.py: Dormand–Prince 5(4), root location in C) and through the scipy path
(``MESHFLIGHT_FMU_LOOP=python``: DOP853 and the root location in Python), both at rtol 1e-10 / atol 1e-12
and EVENT_TOL 1e-12; three cases: state events only, plus a time event (kick at 1 s), plus a step event
after every accepted step.  Instantiation is excluded (timed: the do_step loop); best of five each,
interleaved.  Also measured: the largest differences of the two paths (event times, states).

Prints the figures and writes benchmarks/results/fmu_me_events.json.

Run: ``python benchmarks/bench_fmu_me_events.py``
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))

from fmi_fixtures import build_fmu  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.stepping import FmuInstance  # noqa: E402

H, N = 0.01, 300
CASES = {"state events": {}, "+ time event": dict(t_kick=1.0, dv=2.0),
         "+ step events": dict(t_kick=1.0, dv=2.0, step_events=1.0)}


def run(path: str, loop: str | None, starts: dict):
    """``(seconds of the do_step loop, state event times, outputs per step, events handled)``."""
    if loop is None:
        os.environ.pop("MESHFLIGHT_FMU_LOOP", None)
    else:
        os.environ["MESHFLIGHT_FMU_LOOP"] = loop
    inst = FmuInstance(FmuBlock("ball", path=path, **starts))
    try:
        assert (inst._compiled_me() is not None) == (loop is None)
        rows = np.zeros((N, 2))
        t0 = time.perf_counter()
        for k in range(N):
            inst.do_step(k * H, H)
            rows[k] = inst.get_outputs((k + 1) * H)[:2]
        dt = time.perf_counter() - t0
    finally:
        inst.free()
    return dt, np.array([t for t, kind in inst.events if kind == "state"]), rows, len(inst.events)


def case(path: str, starts: dict) -> dict:
    """Best of five of each path, interleaved, and how far apart they are."""
    fast, slow = [], []
    for _ in range(5):
        fast.append(run(path, None, starts))
        slow.append(run(path, "python", starts))
    tf, ts = min(r[0] for r in fast), min(r[0] for r in slow)
    return {"compiled_s": tf, "scipy_s": ts, "ratio": ts / tf, "us_per_step_compiled": tf / N * 1e6,
            "us_per_step_scipy": ts / N * 1e6, "state_events": len(fast[0][1]),
            "events_handled_compiled": fast[0][3], "events_handled_scipy": slow[0][3],
            "max_event_time_difference": float(np.max(np.abs(fast[0][1] - slow[0][1]))),
            "max_state_difference": float(np.max(np.abs(fast[0][2] - slow[0][2])))}


def main() -> None:
    out = {"H": H, "steps": N, "runs": "best of 5, interleaved", "load": os.getloadavg()[0], "fmus": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, label in (("bball", "FMI 2"), ("bball3", "FMI 3")):
            d = os.path.join(tmp, name)
            os.mkdir(d)
            path = build_fmu(name, d)
            out["fmus"][label] = {c: case(path, s) for c, s in CASES.items()}
    os.environ.pop("MESHFLIGHT_FMU_LOOP", None)
    for label, cases in out["fmus"].items():
        for c, r in cases.items():
            print(f"{label:6s} {c:14s} compiled {r['us_per_step_compiled']:8.1f} µs/step  scipy "
                  f"{r['us_per_step_scipy']:8.1f} µs/step  x{r['ratio']:5.1f}  events {r['state_events']} "
                  f"(Δt {r['max_event_time_difference']:.1e} s, Δx {r['max_state_difference']:.1e})")
    res = os.path.join(ROOT, "benchmarks", "results", "fmu_me_events.json")
    with open(res, "w") as fh:
        json.dump(out, fh, indent=2)
    print("wrote", os.path.relpath(res, ROOT))


if __name__ == "__main__":
    main()
