"""Parameters as data (issue 12, item 8): a τ sweep of the Chapter 2 platoon, structural cache against per-value compiles.

Each point loads ``thesis/ch2_predecessor.toml`` with ``vehicle.tau`` set,
linearizes it and co-simulates 2 s.  Two ways, interleaved in the same run:

* ``structural`` — the compile cache as shipped, keyed on
  :meth:`Block.structure` with τ an input of the compiled functions: the
  first point compiles, the others reuse;
* ``per_value`` (the baseline) — the former cache: every parameter a
  constant of the functions and part of the key, so each τ compiles the
  vehicle again (reproduced by keying on the values and compiling with no
  data parameters, in a fresh cache).

Prints the figures and writes benchmarks/results/param_sweep.json.  Run: ``python benchmarks/bench_param_sweep.py``.
"""
from __future__ import annotations

import json
import os
import time
from unittest import mock

import numpy as np

import meshflight as mf
from meshflight.components import base
from meshflight.topologies import path

HERE = os.path.dirname(os.path.abspath(__file__))
TAUS = np.linspace(0.05, 0.5, 20)


def _per_value_key(block):
    """The former key: every dynamics parameter's value (``signature()``), nothing as data."""
    return ("per_value",) + block.signature(), ()


def sweep(per_value: bool) -> tuple[float, int, list[float], float]:
    """Seconds for the whole sweep, compile-cache misses, the peak spacing error of car 1 per point, and
    the seconds spent compiling (building CompiledBlocks)."""
    cache = base.CompileCache()
    spent = [0.0]
    build = base.CompiledBlock

    def timed(block, data):
        t = time.perf_counter()
        try:
            return build(block, data)
        finally:
            spent[0] += time.perf_counter() - t
    patches = [mock.patch.object(base, "COMPILE_CACHE", cache), mock.patch.object(base, "CompiledBlock", timed)]
    if per_value:
        patches.append(mock.patch.object(base, "structure_key", _per_value_key))
    for p in patches:
        p.start()
    try:
        peaks = []
        t0 = time.perf_counter()
        for tau in TAUS:
            d = mf.load(path("thesis/ch2_predecessor.toml"), overrides={"vehicle.tau": float(tau)})
            mf.linearize(d)
            r = mf.simulate(d, 2.0, progress=False)
            peaks.append(float(np.max(np.abs(r["e1.e"]))))
        return time.perf_counter() - t0, cache.misses, peaks, spent[0]
    finally:
        for p in patches:
            p.stop()


def main() -> None:
    sweep(False)                                     # warm imports and the loader
    runs = {"structural": [], "per_value": []}
    for _ in range(5):
        for kind in runs:
            runs[kind].append(sweep(kind == "per_value"))
    best = {k: min(v, key=lambda r: r[0]) for k, v in runs.items()}
    same = best["structural"][2] == best["per_value"][2]
    out = {
        "points": len(TAUS),
        "structural_s": best["structural"][0], "structural_misses": best["structural"][1],
        "per_value_s": best["per_value"][0], "per_value_misses": best["per_value"][1],
        "ratio_per_value_to_structural": best["per_value"][0] / best["structural"][0],
        "structural_compile_s": best["structural"][3], "per_value_compile_s": best["per_value"][3],
        "identical_results": bool(same),
        "load_average": os.getloadavg()[0],
    }
    for k, v in out.items():
        print(f"{k:32s} {v}")
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "param_sweep.json"), "w") as f:
        json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
